"""The floating Robotiq 3-finger hand: its model (URDF), its controller, and one grasp trial."""
