# plant_simulator parameters. micro-platform run overrides clock_mode (lockstep), duration_s and the graph waits.
/platform/plant_simulator:
  ros__parameters:
    clock_mode: realtime        # realtime (wall clock, like hardware) | lockstep (publishes /clock)
    rate_hz: 1000.0             # sample rate (Hz)
    duration_s: 0.0             # simulated seconds, then exit; 0 = run until stopped
    voltage_bias: 5.0           # operating point (V)
    saturate: true              # clamp inputs to 0..10 V like the amplifier
    input_delay_samples: 0
    hysteresis: false           # Bouc-Wen piezo hysteresis
    noise_std: [0.0, 0.0, 0.0]  # output noise (m, m, rad)
    quantisation: [0.0, 0.0, 0.0]
    seed: 0
    command_timeout_s: 0.5      # hold the last command after this long without one (s, steady time)
    start_timeout_s: 60.0       # lockstep: longest wait for the graph (s)
