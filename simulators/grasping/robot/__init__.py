"""The UR5 arm that carries the hand and the camera: model, IK, collision, planning, execution."""
