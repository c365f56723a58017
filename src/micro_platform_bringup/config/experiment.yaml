# experiment node: the paper's single-axis steps by default (experiments.paper_steps()).
/platform/experiment:
  ros__parameters:
    experiment: steps           # steps | simultaneous
    experiment_file: ''         # YAML schedule (overrides experiment); format: docs/interfaces.md
    wait_for_nodes: [fine_controller]  # nodes whose pose_cmd readers must be matched before the schedule goes out
