# kinematics node: no tunable parameters yet (geometry defaults: docs/modelling.md).
/platform/kinematics:
  ros__parameters: {}
