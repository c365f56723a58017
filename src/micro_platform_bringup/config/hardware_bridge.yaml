# Parameters of /platform/hardware_bridge (loaded by launch/hw.launch.py). SI units: V, V/s, s, m.
# Lists are per channel [ch1, ch2, ch3]; write floats as floats (5.0, not 5): parameter types are fixed.
# Every value is validated at configure and on every set (bad values are rejected with the reason);
# changes made while configured take effect at the next configure.
/platform/hardware_bridge:
  ros__parameters:
    driver: link                                 # link | nidaqmx
    device_address: udp://127.0.0.1:47000        # link: udp://HOST:PORT (loopback or LAN) or serial:///dev/ttyACM0?baudrate=2000000
    link_key_file: ""                            # link: pre-shared key file (mode 0600), same on the device; make one with
                                                 # "python -m micro_platform_hw.link_crypto new-key PATH"
                                                 # nidaqmx: Dev1 (ao0:2, ctr0..2) or Dev1?ao=ao0:2&ctr=ctr0,ctr1,ctr2
    sample_rate_hz: 1000.0                       # scales published and set-points sent at this rate
    voltage_min: [0.0, 0.0, 0.0]                 # per-channel soft limits inside the hard 0..10 V range
    voltage_max: [10.0, 10.0, 10.0]              # budget here for any DC offset set on the amplifier front panel
    safe_voltage: [0.0, 0.0, 0.0]                # parked output when disabled/faulted (0 V: piezo unstressed; see docs/hardware.md)
    slew_rate_v_per_s: 1000.0                    # largest output rate of change, ramps to safe included
    watchdog_s: 0.1                              # host watchdog: no fine/voltage_cmd for this long -> ramp to safe + latch
    max_consecutive_rejects: 10                  # non-finite/malformed commands in a row that latch a fault
    device_watchdog_ms: 100                      # the board's own watchdog (sent in CMD_CONFIG)
    reply_timeout_s: 0.1                         # link watchdog: no valid reply for this long -> fault
    stale_s: 0.1                                 # link watchdog: counter latch time not advancing for this long -> fault
    max_scale_speed_m_s: 0.2                     # encoder plausibility: faster jumps latch a fault (0 disables)
    reply_wait_s: 0.0007                         # per cycle wait for the reply (late replies are used next cycle)
    scale_resolution_m: 5.0e-9                   # metres per count (ST 3088, 20 um period x 4096 interpolation)
    scale_sign: [1, 1, 1]                        # +1/-1 per scale (mounting direction)
    dac_range_v: [0.0, 10.0]                     # volts at DAC code 0 and 65535
    configure_timeout_s: 2.0                     # how long configure waits for the device to answer
    diagnostics_rate_hz: 10.0
    autostart: false                             # configure + activate at start (like --autostart)
    trigger: timer                               # timer (hardware) | command (one exchange per command: HIL with a lockstep emulator)
    clock_source: host                           # host (stamp = host time of the sample) | device (device latch time, also on /clock)
    keepalive_period_s: 0.02                     # command trigger: KEEPALIVE frame when no command for this long
    start_wait_subscribers: ""                   # command trigger: first sample once these match, e.g. "scales:2,pose:2"
    start_wait_publishers: ""                    # command trigger: ... and these, e.g. "fine/voltage_cmd:1,pose:1"
    coarse_axes: false                           # coarse/state + coarse/position_cmd over the link (device with coarse drives)
    coarse_stale_s: 0.5                          # coarse command older than this -> axes held at the encoders, velocity 0
    coarse_parameters: ""                        # coarse_stage.yaml for travel and drive limits ("" = the packaged one)
