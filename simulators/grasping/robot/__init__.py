"""The UR5 arm that carries the hand and the camera (one module per step of the chain).

- ``ur5``: the arm from its DH table, the tool and camera transforms, the URDF writer;
- ``kinematics``: the arm body in pybullet, forward kinematics, IK with restarts and FK check;
- ``collision``: sphere model of the arm against the table and V (the TSDF), self-collision;
- ``planner``: RRT-Connect (OMPL), shortcut smoothing, time parameterisation;
- ``views``: the flange camera's trajectory for perception;
- ``cell``: one grasp through the whole chain, with the hand trial (``ArmCell``).
"""
