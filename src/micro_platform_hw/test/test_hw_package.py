"""Package tests of micro_platform_hw (``colcon test``): frame stuffing against the published COBS
examples."""

from micro_platform_hw.protocol import cobs_decode, cobs_encode


def test_cobs_matches_the_reference_examples() -> None:
    """Cheshire and Baker's examples: 00 -> 01 01; 11 22 00 33 -> 03 11 22 02 33; and back."""
    for raw, stuffed in (
        (b'\x00', b'\x01\x01'),
        (b'\x11\x22\x00\x33', b'\x03\x11\x22\x02\x33'),
        (b'\x11\x22\x33\x44', b'\x05\x11\x22\x33\x44'),
    ):
        assert cobs_encode(raw) == stuffed
        assert cobs_decode(stuffed) == raw
