"""Depth rendering speed: Open3D ray casting vs pybullet's TinyRenderer, and the scene budget.

Two scenes, each a 0.6 m table slab (top at z = 0, yawed by 3 degrees) and one object mesh,
loaded into pybullet as visual meshes and handed to Open3D as the same triangles: a 64-sided
cylinder, 8 cm across and 10 cm tall, with a 12-sided prism on top (216 triangles), and a fine
sphere of radius 5 cm (9800 triangles, like a scanned object). Six 640 x 480 views on the
default camera circle. Then the same comparison on four scenes of the simulator's training
set (GraspSimulator("train"), seeds 0-3), when the simulator is importable.

Measured (median over repeats, wall clock):
- ms per 640 x 480 depth image (wall clock and CPU time summed over this process's threads,
  the per-core cost, which is what counts when every core runs its own simulator),
  pybullet TinyRenderer (one core);
- ms per image, Open3D ray casting with one thread and with all threads, rays cached (a
  simulator renders every scene from the same cameras), and with the rays rebuilt;
- agreement of the images: the fraction of pixels where exactly one renderer sees a surface,
  the median |difference| in depth where both do, and the fraction within 2 mm;
- ms per scene for depth (6 views) + dex noise + TSDF (N = 40 and N = 120), at 640 x 480 and
  at 320 x 240, with each renderer;
- how far the fused TSDF's object points of a known box lie from its faces, at both image
  sizes (the speed/accuracy trade-off of rendering fewer pixels).

Open3D's TSDF integration runs OpenMP threads whose spin-waiting burns a shared core: on this
2-core machine under load, TSDF fusion at N = 40 took 46 ms CPU with the default wait policy
and 15 ms with OMP_WAIT_POLICY=PASSIVE. This script sets OMP_WAIT_POLICY=PASSIVE unless the
environment sets it (data generation scripts should do the same); the value is recorded.

Writes benchmarks/results/render_speed.json and render_speed.md.

Run: .venv/bin/python benchmarks/render_speed.py [--repeats 5]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before any OpenMP runtime starts

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402
import pybullet  # noqa: E402

from simulators.grasping.perception.camera import CameraIntrinsics, camera_extrinsics  # noqa: E402
from simulators.grasping.perception.depth import (  # noqa: E402
    DEFAULT_RENDERER,
    RaycastRenderer,
    add_dex_noise,
    box_mesh,
    render_depth_pybullet,
)
from simulators.grasping.perception.tsdf import tsdf_from_depth  # noqa: E402

RESULTS = Path(__file__).parent / "results"


def prism_mesh(radius: float, z0: float, z1: float, sides: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed regular prism (a cylinder for many sides) about the z axis."""
    angles = 2 * np.pi * np.arange(sides) / sides
    ring = np.c_[radius * np.cos(angles), radius * np.sin(angles)]
    vertices = np.r_[
        np.c_[ring, np.full(sides, z0)], np.c_[ring, np.full(sides, z1)], [[0, 0, z0], [0, 0, z1]]
    ]
    faces = []
    for i in range(sides):
        j = (i + 1) % sides
        faces += [
            [i, j, sides + j],
            [i, sides + j, sides + i],
            [2 * sides, j, i],
            [2 * sides + 1, sides + i, sides + j],
        ]
    return vertices, np.array(faces)


def table_mesh() -> tuple[np.ndarray, np.ndarray]:
    yaw = np.radians(3.0)
    t = np.eye(4)
    t[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    t[:3, 3] = [0.004, -0.003, -0.02]
    return box_mesh([0.3, 0.3, 0.02], t)


def scene_meshes(high_poly: bool = False) -> list[tuple[np.ndarray, np.ndarray]]:
    """The table and a cylinder with a cap (216 triangles) or a fine sphere (9800)."""
    if high_poly:
        sphere = o3d.geometry.TriangleMesh.create_sphere(radius=0.05, resolution=50)
        vertices = np.asarray(sphere.vertices) + [0.03, -0.02, 0.05]
        return [table_mesh(), (vertices, np.asarray(sphere.triangles))]
    body_v, body_f = prism_mesh(0.04, 0.0, 0.10, 64)
    cap_v, cap_f = prism_mesh(0.02, 0.10, 0.13, 12)
    vertices = np.r_[body_v, cap_v] + [0.03, -0.02, 0.0]
    faces = np.r_[body_f, cap_f + len(body_v)]
    return [table_mesh(), (vertices, faces)]


def pybullet_world(meshes) -> int:
    client = pybullet.connect(pybullet.DIRECT)
    for vertices, faces in meshes:
        visual = pybullet.createVisualShape(
            pybullet.GEOM_MESH,
            vertices=vertices.tolist(),
            indices=faces.ravel().tolist(),
            physicsClientId=client,
        )
        pybullet.createMultiBody(0.0, -1, visual, physicsClientId=client)
    return client


def timed(fn, repeats: int) -> tuple[float, float, object]:
    """Median wall-clock and median CPU seconds (all threads of this process) of fn()."""
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.median(cpu)), out


def scene_budget(render, intr, exts, resolution, repeats, rng) -> tuple[float, float]:
    def once():
        depth = add_dex_noise(render(intr), rng)
        volume = tsdf_from_depth(depth, intr, exts, resolution=resolution)
        volume.object_pose()
        volume.object_bbox()

    wall, cpu, _ = timed(once, repeats)
    return wall, cpu


def compare_renderers(meshes, intr, exts, repeats: int) -> dict:
    """Per-image cost of both renderers on one scene, and how well their images agree."""
    client = pybullet_world(meshes)
    n = len(exts)
    caster, caster_1 = RaycastRenderer(meshes), RaycastRenderer(meshes, nthreads=1)
    per_image = {}
    wall, cpu, depth_pb = timed(
        lambda: np.stack([render_depth_pybullet(client, intr, e) for e in exts]), repeats
    )
    per_image["pybullet TinyRenderer"] = (wall, cpu)
    caster_1.render_many(intr, exts)  # build and cache the rays
    wall, cpu, depth_rc = timed(lambda: caster_1.render_many(intr, exts), repeats)
    per_image["raycast, 1 thread, cached rays"] = (wall, cpu)
    wall, cpu, _ = timed(lambda: caster.render_many(intr, exts), repeats)
    per_image["raycast, all threads, cached rays"] = (wall, cpu)
    wall, cpu, _ = timed(lambda: RaycastRenderer(meshes).render_many(intr, exts), repeats)
    per_image["raycast, all threads, new scene (BVH build)"] = (wall, cpu)
    pybullet.disconnect(client)
    per_image = {
        k: {"wall_ms": round(1000 * w / n, 2), "cpu_ms": round(1000 * c / n, 2)}
        for k, (w, c) in per_image.items()
    }
    seen_pb, seen_rc = depth_pb > 0, depth_rc > 0
    both = seen_pb & seen_rc
    diff = np.abs(depth_pb - depth_rc)[both]
    agreement = {
        "fraction_pixels_seen_by_one_only": float(np.mean(seen_pb != seen_rc)),
        "fraction_pixels_seen_by_both": float(np.mean(both)),
        "median_abs_diff_mm": float(1000 * np.median(diff)),
        "p99_abs_diff_mm": float(1000 * np.percentile(diff, 99)),
        "fraction_within_2mm": float(np.mean(diff < 0.002)),
    }
    agree = agreement["median_abs_diff_mm"] < 0.5 and agreement["fraction_within_2mm"] > 0.99
    faster = (
        "raycast"
        if per_image["raycast, 1 thread, cached rays"]["cpu_ms"]
        < per_image["pybullet TinyRenderer"]["cpu_ms"]
        else "pybullet"
    )
    return {
        "triangles": int(sum(len(f) for _, f in meshes)),
        "ms_per_image": per_image,
        "agreement": agreement,
        "images_agree": bool(agree),
        "faster_per_core": faster,
    }


def training_scene_meshes(seeds=(0, 1, 2, 3)) -> list:
    """World-frame meshes of a few scenes of the simulator's training set (table + object)."""
    from simulators.grasping import GraspSimulator
    from simulators.grasping.world.scene import sample_latent

    sim = GraspSimulator("train")
    meshes = [
        sim.world(sample_latent(seed, sim.objects, sim.config.scene)).meshes() for seed in seeds
    ]
    sim.close()
    return meshes


def box_accuracy(intr: CameraIntrinsics, exts, resolution: int) -> dict:
    """Distance of the TSDF's object points to the faces of a known box (10 x 3 x 8 cm)."""
    half = np.array([0.05, 0.015, 0.04])
    t = np.eye(4)
    t[:2, :2] = [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]]
    t[:3, 3] = [0.06, -0.04, half[2]]
    depth = RaycastRenderer([table_mesh(), box_mesh(half, t)]).render_many(intr, exts)
    volume = tsdf_from_depth(depth, intr, exts, resolution=resolution)
    local = (volume.object_points() - t[:3, 3]) @ t[:3, :3]
    q = np.abs(local) - half
    dist = np.abs(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))
    return {
        "image": f"{intr.width}x{intr.height}",
        "N": resolution,
        "median_mm": round(1000 * float(np.median(dist)), 3),
        "p99_mm": round(1000 * float(np.percentile(dist, 99)), 3),
        "voxel_mm": round(1000 * volume.voxel_size, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    intr = CameraIntrinsics()
    exts = camera_extrinsics(6)
    scenes = {
        "cylinder (216 triangles)": scene_meshes(False),
        "fine sphere (9800 triangles)": scene_meshes(True),
    }
    comparisons = {
        name: compare_renderers(m, intr, exts, args.repeats) for name, m in scenes.items()
    }
    try:
        for seed, m in enumerate(training_scene_meshes()):
            comparisons[f"training scene, seed {seed}"] = compare_renderers(
                m, intr, exts, args.repeats
            )
    except Exception as error:  # the simulator is optional here; its absence is recorded
        comparisons["training scenes"] = {"skipped": repr(error)}
    meshes = scenes["cylinder (216 triangles)"]
    client = pybullet_world(meshes)
    caster = RaycastRenderer(meshes)

    rng = np.random.default_rng(0)
    renders = {
        "raycast": lambda i: caster.render_many(i, exts),
        "pybullet": lambda i: np.stack([render_depth_pybullet(client, i, e) for e in exts]),
    }
    budget = []
    for name, render in renders.items():
        for scale in (1.0, 0.5):
            i = intr.scaled(scale)
            render(i)  # warm the ray cache
            for n in (40, 120):
                wall, cpu = scene_budget(render, i, exts, n, args.repeats, rng)
                budget.append(
                    {
                        "renderer": name,
                        "image": f"{i.width}x{i.height}",
                        "views": len(exts),
                        "N": n,
                        "wall_ms": round(1000 * wall, 1),
                        "cpu_ms": round(1000 * cpu, 1),
                    }
                )
    pybullet.disconnect(client)
    accuracy = [
        box_accuracy(intr.scaled(scale), exts, n) for n in (40, 120) for scale in (1.0, 0.5)
    ]

    result = {
        "scenes": "table slab + object mesh; 6 views on the default camera circle, 640x480",
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "open3d": o3d.__version__,
            "pybullet_api": pybullet.getAPIVersion(),
            "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY"),
            "load_average_1min": round(os.getloadavg()[0], 2),
        },
        "repeats": args.repeats,
        "comparisons": comparisons,
        "default_renderer": DEFAULT_RENDERER,
        "scene_budget": budget,
        "box_tsdf_accuracy": accuracy,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "render_speed.json").write_text(json.dumps(result, indent=2) + "\n")

    lines = [
        "# Depth rendering speed (benchmarks/render_speed.py)",
        "",
        f"6 views at 640x480; {os.cpu_count()} CPUs shared with other jobs (load average "
        f"{os.getloadavg()[0]:.1f}, so wall times are inflated); median of {args.repeats} "
        "repeats. CPU ms = CPU time of all threads of the process, the cost per core. "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}.",
        "",
    ]
    pb, rc1, rc = (
        "pybullet TinyRenderer",
        "raycast, 1 thread, cached rays",
        "raycast, all threads, cached rays",
    )
    lines += [
        "| scene | triangles | pybullet CPU ms / image | raycast CPU ms / image (1 thread) | "
        "pybullet wall ms | raycast wall ms (all threads) | raycast wall ms (new BVH) | "
        "median abs diff mm | within 2 mm | seen by one only | faster per core |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c in comparisons.items():
        if "skipped" in c:
            lines.append(f"| {name}: skipped ({c['skipped']}) |")
            continue
        t, g = c["ms_per_image"], c["agreement"]
        lines.append(
            f"| {name} | {c['triangles']} | {t[pb]['cpu_ms']:.1f} | {t[rc1]['cpu_ms']:.1f} | "
            f"{t[pb]['wall_ms']:.1f} | {t[rc]['wall_ms']:.1f} | "
            f"{t['raycast, all threads, new scene (BVH build)']['wall_ms']:.1f} | "
            f"{g['median_abs_diff_mm']:.4f} | {g['fraction_within_2mm']:.4f} | "
            f"{g['fraction_pixels_seen_by_one_only']:.2g} | {c['faster_per_core']} |"
        )
    lines.append("")
    lines += [
        f"Default renderer: {DEFAULT_RENDERER}.",
        "",
        "Scene budget: depth (6 views) + dex noise + TSDF + object pose and box.",
        "",
        "| renderer | image | N | wall ms per scene | CPU ms per scene |",
        "|---|---|---|---|---|",
        *[
            f"| {b['renderer']} | {b['image']} | {b['N']} | {b['wall_ms']} | {b['cpu_ms']} |"
            for b in budget
        ],
        "",
    ]
    lines += [
        "TSDF accuracy vs image size: |distance| of the object points of a fused noise-free "
        "10 x 3 x 8 cm box to its faces.",
        "",
        "| image | N | voxel mm | median mm | 99th percentile mm |",
        "|---|---|---|---|---|",
        *[
            f"| {a['image']} | {a['N']} | {a['voxel_mm']} | {a['median_mm']} | {a['p99_mm']} |"
            for a in accuracy
        ],
        "",
    ]
    (RESULTS / "render_speed.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
