"""Output overhead benchmark: write time of one 128000-particle frame (XDMF/HDF5, VTU, walls,
checkpoint) and, under mpiexec, gather-to-rank-0 vs per-rank pieces.

usage: python scripts/bench_output.py [N] [REPEATS]            # serial writers
       mpiexec -n 2 python scripts/bench_output.py [N] [REPEATS]  # + gather vs pieces

Prints one JSON object (rank 0). Data: N particles with the fields and dtypes pdem writes
(position, id, type, radius, mass, v, omega; f and rank optional), synthetic values.
"""
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from decomposition import world_comm
from pdem.io import VtuParticleWriter, XdmfParticleWriter, write_checkpoint


def fields(n, seed=0, lo=0):
    rng = np.random.default_rng(seed)
    return {"position": rng.random((n, 3)), "id": np.arange(lo, lo + n, dtype=np.int64),
            "type": np.zeros(n, np.int32), "radius": np.full(n, 0.003),
            "mass": np.full(n, 4.5e-4), "v": rng.normal(size=(n, 3)),
            "omega": rng.normal(size=(n, 3))}


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), float(np.median(times))


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 128000
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    comm = world_comm()
    res = {"particles": n, "ranks": comm.size}
    with tempfile.TemporaryDirectory(dir=".") as tmp:
        tmp = Path(tmp)
        if comm.rank == 0:
            data = fields(n)
            xw = XdmfParticleWriter(tmp / "x")
            vw = VtuParticleWriter(tmp / "v")
            step = iter(range(10 ** 6))
            res["xdmf_frame_s"] = best_of(lambda: xw.write_frame(next(step), 0.0, data), repeats)
            res["vtu_frame_s"] = best_of(lambda: vw.write_frame(next(step), 0.0, data), repeats)
            res["h5_bytes_per_frame"] = (tmp / "x" / "particles.h5").stat().st_size // (repeats)
            state = dict(data, v=data["v"], f=data["v"], torque=data["omega"],
                         position_at_build=data["position"],
                         pair_ids=np.zeros((6 * n // 2, 2), np.int64),
                         pair_springs=np.zeros((6 * n // 2, 3)),
                         wall_springs=np.zeros((n, 6, 3)),
                         removed_ids=np.zeros(0, np.int64), energy_reference=np.zeros(2),
                         step=1, time=0.0, dt=1e-6, n_total_initial=n, removed=0,
                         skin=0.0009, ghost_width=0.0069,
                         removed_energy=0.0, rebuilds=0, last_overlap_ratio=0.0,
                         last_contacts=0, last_wall_contacts=0)
            res["checkpoint_s"] = best_of(lambda: write_checkpoint(
                tmp / "checkpoint.h5", state, scene_toml="", scene_resolved={}, scene_name="b",
                scene_source="b", pdem_version="bench"), max(1, repeats // 2))
        if comm.size > 1:
            # the pieces a rank holds (n / size particles each)
            m = n // comm.size
            mine = fields(m, seed=comm.rank, lo=comm.rank * m)
            tmp_all = comm.bcast(str(tmp), root=0)

            def gathered():
                """All ranks' pieces on rank 0, merged in id order (None elsewhere)."""
                pieces = comm.gather(mine, root=0)
                if pieces is None:
                    return None
                merged = {k: np.concatenate([p[k] for p in pieces]) for k in mine}
                order = np.argsort(merged["id"], kind="stable")
                return {k: np.ascontiguousarray(v[order]) for k, v in merged.items()}

            def gather():
                gathered()
                comm.barrier()

            def gather_write():
                merged = gathered()
                if merged is not None:
                    gw.write_frame(next(gstep), 0.0, merged)
                comm.barrier()

            def pieces_write():
                pw.write_frame(next(pstep), 0.0, mine)
                comm.barrier()

            gw = XdmfParticleWriter(Path(tmp_all) / "g") if comm.rank == 0 else None
            pw = XdmfParticleWriter(Path(tmp_all) / f"p{comm.rank}")
            gstep, pstep = iter(range(10 ** 6)), iter(range(10 ** 6))
            comm.barrier()
            r_gather = best_of(gather, repeats)
            r_gw = best_of(gather_write, repeats)
            r_pw = best_of(pieces_write, repeats)
            if comm.rank == 0:
                res["gather_only_s"] = r_gather
                res["gather_then_rank0_xdmf_s"] = r_gw
                res["per_rank_pieces_xdmf_s"] = r_pw
        comm.barrier()
    if comm.rank == 0:
        # default interval of the default scene (sandpile): 0.05 s at dt = 5e-6 s
        steps_between = int(round(0.05 / 5e-6))
        for rate in (2e6, 4e6):
            res[f"steps_between_frames_s_at_{rate:.0e}"] = steps_between * n / rate
        print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
