"""Fusion targets (issue 4), measured in one run; writes bench/fusion.json.

On a simulated office flight with default noise: semantic-only vs EKF vs iSAM2 (ATE, RPE
over 1 s), 30 % and 50 % false fixes, a kidnap (time back under 25 cm), the construction
site (no confident wrong output); estimator update time per frame, and how it grows over a
long run (synthetic inputs, 10,000 keyframes).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fusion.config import load_config
from fusion.estimator.config import FusionConfig
from fusion.estimator.isam2 import Isam2Estimator
from fusion.pipeline.localize import run_sequence
from fusion.pipeline.mapping import map_sequence
from fusion.synthetic import synthetic_run
from semantic import __version__
from semantic.io import read_tum_trajectory
from semantic.sim.simulate import simulate

OUT = Path(__file__).with_name("fusion.json")


def run(flight: Path, smap: Path, work: Path, mode: str, overrides: list[str]) -> dict:
    cfg = load_config(None, ["output.record=false", *overrides])
    summary = run_sequence(flight, smap, cfg, mode, work / "results", progress=False)
    m = summary.metrics
    ev = m.get("evaluation") or {}
    out = {
        "ate_rmse_m": ev.get("ate", {}).get("position_m", {}).get("rmse"),
        "ate_rot_rmse_deg": ev.get("ate", {}).get("rotation_deg", {}).get("rmse"),
        "rpe_1s_m": (ev.get("rpe") or {}).get("translation_m", {}).get("rmse"),
        "rpe_1s_deg": (ev.get("rpe") or {}).get("rotation_deg", {}).get("rmse"),
        "recall": ev.get("recall", {}).get("fractions"),
        "frames": summary.frames,
        "frames_with_estimate": ev.get("matched"),
    }
    if "fused" in m:
        f = m["fused"]
        out.update(
            status=f["status"],
            update_ms=f.get("update_ms"),
            events=f["events"][:10],
            fixes_accepted=f["fixes_accepted"],
            fixes_rejected=f["fixes_rejected"],
        )
    out["folder"] = str(summary.folder)
    return out


def kidnap_recovery(folder: Path, gt_path: Path, kidnap_t: float) -> float | None:
    """Seconds from the kidnap until the error is under 25 cm and stays there."""
    est, gt = read_tum_trajectory(folder / "trajectory.txt"), read_tum_trajectory(gt_path)
    T_gt, ok = gt.interpolate(est.t, 0.05)
    err = np.linalg.norm(est.poses[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    after = (est.t >= kidnap_t) & ok
    bad = np.flatnonzero(after & (err >= 0.25))
    if not after.any():
        return None
    last_bad = est.t[bad[-1]] if len(bad) else kidnap_t
    return float(last_bad - kidnap_t) if last_bad < est.t[-1] else None


def update_scaling(keyframes: int) -> dict:
    """iSAM2 update time at the start and the end of a long synthetic run."""
    duration = keyframes * FusionConfig().keyframe_interval
    data = synthetic_run(duration=duration, seed=7)
    est = Isam2Estimator(data.calibration, FusionConfig())
    times = []
    for frame in data.inputs:
        start = time.perf_counter()
        est.process(frame)
        times.append(time.perf_counter() - start)
    times = np.array(times) * 1e3
    early, late = times[300:1300], times[-1000:]
    return {
        "frames": len(times),
        "keyframes": keyframes,
        "early_median_ms": float(np.median(early)),
        "late_median_ms": float(np.median(late)),
        "late_over_early": float(np.median(late) / np.median(early)),
        "median_ms": float(np.median(times)),
        "p95_ms": float(np.percentile(times, 95)),
    }


def main() -> None:
    quick = "--quick" in sys.argv
    work = Path(tempfile.mkdtemp(prefix="semfuse-bench-"))
    try:
        sim = load_config(None, ["simulation.camera.fps=10"]).simulation
        simulate("office", work / "map", "mapping", 60.0, 1, sim, progress=False)
        map_sequence(work / "map", work / "office.npz", load_config(), progress=False)
        flight_s = 10.0 if quick else 20.0
        simulate(
            "office",
            work / "flight",
            "flight",
            flight_s,
            2,
            load_config().simulation,
            progress=False,
        )
        kidnap_t = flight_s / 2 + 2.0
        kid_cfg = load_config(None, [f"simulation.trajectory.kidnap_at={kidnap_t}"]).simulation
        simulate("office", work / "kidnap", "flight", flight_s, 3, kid_cfg, progress=False)
        smap = work / "office.npz"
        result: dict = {
            "semfuse": __version__,
            "commit": subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
            ).stdout.strip(),
            "office": {
                "semantic": run(work / "flight", smap, work, "semantic", []),
                "ekf": run(work / "flight", smap, work, "fused", ["fusion.estimator=ekf"]),
                "isam2": run(work / "flight", smap, work, "fused", []),
            },
            "false_fixes": {
                f"{int(100 * r)}%": {
                    e: run(
                        work / "flight",
                        smap,
                        work,
                        "fused",
                        [f"fusion.false_fixes.rate={r}", f"fusion.estimator={e}"],
                    )
                    for e in ("isam2", "ekf")
                }
                for r in (0.3, 0.5)
            },
        }
        kid = run(work / "kidnap", smap, work, "fused", [])
        kid["recovery_s"] = kidnap_recovery(
            Path(kid["folder"]), work / "kidnap" / "groundtruth.txt", 1000.0 + kidnap_t
        )
        result["kidnap"] = kid
        simulate("construction_site", work / "site_map", "mapping", 40.0, 4, sim, progress=False)
        simulate(
            "construction_site",
            work / "site",
            "flight",
            10.0,
            5,
            load_config().simulation,
            progress=False,
        )
        try:
            map_sequence(work / "site_map", work / "site.npz", load_config(), progress=False)
            result["construction_site"] = run(work / "site", work / "site.npz", work, "fused", [])
        except Exception as exc:  # noqa: BLE001 - an unmappable site is the honest outcome
            result["construction_site"] = {"map": str(exc)}
        result["update_scaling"] = update_scaling(1000 if quick else 10_000)
        for section in result["office"].values():
            section.pop("folder", None)
        OUT.write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result, indent=2))
    finally:
        shutil.rmtree(work)


if __name__ == "__main__":
    main()
