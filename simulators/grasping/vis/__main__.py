"""``python -m simulators.grasping.vis``: draw a grasp of a scene (see ``vis.grasp.main``)."""

from simulators.grasping.vis.grasp import main

main()
