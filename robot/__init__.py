"""The Unitree G1: MuJoCo model and simulation, SMPL -> G1 retargeting (placo kinematics
QP) and whole-body QP control (placo dynamics).

- `robot.g1`: the 29-DoF G1 built at run time from the URDF and meshes of the PyPI
  package `example-robot-data`, in an engine.scene world (free base, torque motors at
  the URDF's effort limits, foot boxes, `head_cam` and `d435` cameras, a 2 ms step,
  the `stand` keyframe); joint names, limits and MuJoCo index helpers.
- `robot.sim`: the `Robot` interface (observe / act / reset) and `SimulatedG1`, its
  MuJoCo implementation (real-time pacing, head-camera rendering, PD helper with
  Unitree's gains).
- `robot.world`: the world the live robot stands in (`egoprimo run --scene`: the furnished
  default, the empty room, a random synthetic-world room, a scene file) and its start
  footprint, which no object may stand on.

- `robot.retarget`: SMPL joints -> G1 with placo's kinematics QP (named tasks whose
  weights sit in `RetargetConfig`; stance feet pinned on the floor; CoM over the
  support polygon; online `step` and offline `retarget_clip` from the same code).
- `robot.robot_csv`: `RobotMotion` and its 36-column CSV (+ npz) file.

Whole-body control is not built yet (issue 7)."""
