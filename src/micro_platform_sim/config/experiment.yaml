# experiment node: the paper's single-axis steps by default (experiments.paper_steps()).
/platform/experiment:
  ros__parameters:
    experiment: steps           # steps | simultaneous
    experiment_file: ''         # YAML schedule (overrides experiment); format: micro_platform_sim/experiment.py
    min_subscribers: 1          # pose_cmd subscribers to wait for before publishing the schedule
