# Coarse stage model: three vertical servo linear axes Y_C1..Y_C3 (one per leg), SI units.
# The paper gives no coarse dynamics; these values are assumptions for a DC-servo ball-screw linear axis with a
# rotary encoder, the usual coarse stage under a piezo fine stage. Where a value comes from is said beside it.
# Loaded by micro_platform_control.coarse.load_coarse_parameters(); docs/dual_stage.md explains the model.
axis:
  # Position loop: proportional, velocity command = v_ff + omega_p (p_ref - p_encoder).
  # 20 Hz closed-loop position bandwidth: typical of a ball-screw stage (screw/coupling resonances of a few
  # hundred Hz limit the velocity loop, which limits the position loop to ~1/5 of it).
  position_bandwidth_hz: 20.0
  # Velocity loop (drive): first order, acceleration = k_v (v_cmd - v), k_v = 2 pi * 100 Hz.
  velocity_bandwidth_hz: 100.0
  # Drive limits: 30 mm/s (a 1 mm lead screw at 1800 rpm), 0.4 m/s^2 (peak current over the moving mass).
  velocity_max_m_s: 0.030
  acceleration_max_m_s2: 0.4
  # Encoder resolution: 1 um per count (the issue's "about a micrometre"); coarse/state reports the count.
  resolution_m: 1.0e-6
  # Optional non-idealities (the move experiments switch them on with the values below):
  # backlash of the screw/nut between the encoder (motor side) and the leg, and Coulomb friction as an
  # equivalent deceleration (friction force / moving mass), with stiction at zero velocity.
  backlash_m: 0.0
  coulomb_friction_m_s2: 0.0
  # Travel of every axis (m): leg 3 needs -0.9 .. 51.5 mm for the whole workspace, legs 1, 2 15.3 .. 24.4 mm.
  travel_min_m: -0.005
  travel_max_m: 0.056
  # Integration substeps per loop sample (semi-implicit Euler; k_v dt / substeps = 0.13 at 1 kHz).
  substeps: 5
nonideal:
  # Values used when the experiment switches the coarse non-idealities on (moves experiment, offline proof).
  backlash_m: 2.0e-6
  coulomb_friction_m_s2: 0.02
trajectory:
  # Planner limits (jerk-limited, time-optimal within them), below the drive limits so that the servo
  # tracks the plan without saturating: 25 mm/s, 0.25 m/s^2, 5 m/s^3.
  velocity_max_m_s: 0.025
  acceleration_max_m_s2: 0.25
  jerk_max_m_s3: 5.0
