"""Body-model speed: forward + backward for 100 frames.

    python scripts/bench_body.py [--frames 100] [--vertices 2000] [--repeats 5]

Compares, in the same run and at float32: the folded 24-joint model skinning
only the requested vertices, the same model skinning the full mesh, and Anny's
own full forward pass (104 bones, full mesh). Target: the subset case at least
20x faster than Anny's full forward.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hps_core.body.anny_model import load_anny, make_anny  # noqa: E402


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--vertices", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)

    body = load_anny()
    anny_model = make_anny().to(dtype=torch.float32)
    rng = np.random.default_rng(0)
    contact = body.vertex_set_ids()
    others = np.setdiff1d(np.arange(body.num_vertices), contact)
    subset = np.concatenate([contact, rng.choice(others, max(0, args.vertices - len(contact)), replace=False)])
    full = np.arange(body.num_vertices)
    pose0 = torch.tensor(rng.normal(0, 0.3, (args.frames, 24, 3)), dtype=torch.float32)
    trans0 = torch.tensor(rng.normal(0, 1, (args.frames, 3)), dtype=torch.float32)

    def ours(ids):
        def run():
            pose = pose0.clone().requires_grad_()
            trans = trans0.clone().requires_grad_()
            out = body.forward(pose, trans, ids)
            (out.vertices.square().sum() + out.joints.square().sum()).backward()

        return run

    import roma

    def anny_full():
        rotvec = torch.tensor(
            rng.normal(0, 0.3, (args.frames, anny_model.bone_count, 3)), dtype=torch.float32, requires_grad=True
        )
        deltas = torch.eye(4).repeat(args.frames, anny_model.bone_count, 1, 1)
        deltas = torch.cat(
            [torch.cat([roma.rotvec_to_rotmat(rotvec), deltas[..., :3, 3:]], -1), deltas[..., 3:, :]], -2
        )
        out = anny_model(deltas, pose_parameterization="local-ref")
        out["vertices"].square().sum().backward()

    torch.set_num_threads(torch.get_num_threads())
    rows = [
        (f"folded, {len(subset)} vertices", timed(ours(subset), args.repeats)),
        (f"folded, full mesh ({len(full)})", timed(ours(full), args.repeats)),
        (f"Anny's own forward, full mesh ({anny_model.bone_count} bones)", timed(anny_full, args.repeats)),
    ]
    baseline = rows[-1][1]
    print(
        f"forward + backward, {args.frames} frames, float32, {torch.get_num_threads()} threads, "
        f"median of {args.repeats}"
    )
    print(f"{'case':<48} {'seconds':>9} {'vs Anny':>9}")
    for name, sec in rows:
        print(f"{name:<48} {sec:>9.4f} {baseline / sec:>8.1f}x")
    ratio = baseline / rows[0][1]
    print(
        f"subset speed-up over Anny's full forward: {ratio:.1f}x (target >= 20x): {'PASS' if ratio >= 20 else 'FAIL'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
