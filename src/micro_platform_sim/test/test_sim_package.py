"""Package tests of micro_platform_sim (``colcon test``)."""

import pytest

from micro_platform_control.errors import InvalidInputError
from micro_platform_sim.plant_simulator import parse_count_spec


def test_wait_specs_parse_and_bad_ones_are_named() -> None:
    """'topic:count' entries (count 1 when omitted); a malformed entry is rejected naming it."""
    assert parse_count_spec(['scales:2', 'fine/voltage_cmd', '']) == [
        ('scales', 2),
        ('fine/voltage_cmd', 1),
    ]
    with pytest.raises(InvalidInputError, match="'scales:x'"):
        parse_count_spec(['scales:x'])
