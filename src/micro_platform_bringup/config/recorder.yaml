# recorder node: out must be given per run (-p out:=bags/<name>).
/platform/recorder:
  ros__parameters:
    topics: [pose_cmd, pose, scales, fine/voltage_cmd, /diagnostics]
    flush_period_s: 0.5
    run_metadata: '{}'
