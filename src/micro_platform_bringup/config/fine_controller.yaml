# fine_controller parameters. Used by micro-platform run, sim.launch.py and hw.launch.py.
# SI units. Read-only after start except controller (switchable at run time, bumpless) and stale_timeout_s.
/platform/fine_controller:
  ros__parameters:
    controller: hinf            # pid | h2 | hinf (paper), fast | robust (10 kHz), h2_mimo | hinf_mimo
    rate_hz: 1000.0             # loop rate the laws are discretised for (Hz), 1..20000
    voltage_min: 0.0            # amplifier range (V), 0..10
    voltage_max: 10.0
    voltage_bias: 5.0           # operating point of every leg (V)
    stale_timeout_s: 0.05       # no pose sample for this long (steady time) -> hold and report (s)
    diagnostics_period_s: 1.0   # /diagnostics period (s)
    design_options: '{}'        # JSON for design_laws: tau_c_s, derivative_filter_n, integral_rule, antiwindup_rho
