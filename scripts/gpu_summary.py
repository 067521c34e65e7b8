"""Print one table of the bench JSONs and train logs under a folder (written by scripts/gpu_session.sh)."""

import glob
import json
import os
import re
import sys


def main(folder: str) -> None:
    print(f"{'run':<34}{'step ms':>9}{'env-steps/s':>13}{'rays/s':>10}{'B/env':>9}  notes")
    for path in sorted(glob.glob(os.path.join(folder, "bench_*.json"))):
        b = json.load(open(path))
        name = f"bench {b['num_envs']}x{b['res']}^2 {b.get('color', 'gray')} ir={b.get('integrate_res')}"
        if b.get("bvh_constructor", "default") != "default":
            name += f" {b['bvh_constructor']}"
        if "collision_pieces" not in b:  # before row 20 (docs/performance.md): row-major casts were the default
            name += " tiles" if b.get("cast_tiles") else ""
        else:
            name += ("" if b["cast_tiles"] else " rows") + ("" if b["collision_pieces"] > 1 else " collide1")
        hit, collided = (100 * b.get(k, float("nan")) for k in ("hit_fraction", "collided_fraction"))
        notes = f"cast {b['kernels'].get('cast', float('nan')):.2f} bare cast {b['bare_cast_ms']:.2f} " \
                f"dda {b.get('bare_dda_ms', float('nan')):.2f} ms; " \
                f"hit {hit:.4f}% collided {collided:.2f}%; " \
                f"dcov {b.get('coverage_delta')}; {b.get('device_name', b['device'])}"
        print(f"{name:<34}{b['step_ms']:>9.2f}{b['env_steps_per_s']:>13.3g}{b['rays_per_s']:>10.3g}"
              f"{b['bytes_per_env']:>9.0f}  {notes}")
        if b.get("parts"):
            kt = b["kernels"]
            marks = ", ".join(f"{k} {kt[k]:.2f}" for k in ("integrate_hits", "integrate_walks") if k in kt)
            print(f"{'':<34}{marks} ms; parts: "
                  + ", ".join(f"{k} {v:.2f}" for k, v in b["parts"].items())
                  + "".join(f"; {k}: the step's outcome on {100 * v:.2f} % of the moves"
                            for k, v in b.get("parts_same_collisions", {}).items()))
    for path in sorted(glob.glob(os.path.join(folder, "train_*.log"))):
        lines = [ln for ln in open(path) if ln.startswith("[it ")]
        if not lines:
            print(f"{os.path.basename(path):<34} no iterations")
            continue
        fps = [float(re.search(r"([\d,]+) env-steps/s", ln).group(1).replace(",", "")) for ln in lines]
        tail = lines[-1].strip()
        steady = sorted(fps[1:] or fps)[len(fps[1:] or fps) // 2]
        print(f"{os.path.basename(path):<34}{'':>9}{steady:>13.3g}  median of {len(fps)} its; last: {tail}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "out")
