"""Four boxes as an object set, for tests of the trials of each hand (not a test module)."""

from simulators.grasping.world.meshes import hull_mesh
from simulators.grasping.world.objects import ObjectSet, make_spec
from simulators.grasping.world.primitives import box_points

#: edge lengths (m) of the boxes
BOX_SIZES = [(0.05, 0.06, 0.07), (0.04, 0.08, 0.05), (0.07, 0.05, 0.06), (0.06, 0.06, 0.09)]


def _box(i: int):
    vertices, faces = hull_mesh(box_points(*BOX_SIZES[i]))
    return make_spec(f"boxes/{i}", vertices, faces, "test:box", is_convex=True)


BOXES = ObjectSet("boxes", len(BOX_SIZES), _box)
