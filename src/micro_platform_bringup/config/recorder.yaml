# recorder node: out must be given per run (-p out:=bags/<name>).
/platform/recorder:
  ros__parameters:
    topics: [pose_cmd, pose, scales, fine/voltage_cmd, /diagnostics]
    flush_period_s: 0.5
    max_bag_size_bytes: 0      # split into files of at most this size (0: one file)
    max_bag_duration_s: 0.0    # split every this many seconds of recording (0: one file)
    run_metadata: '{}'
