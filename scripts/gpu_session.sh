#!/usr/bin/env bash
# GPU evidence in one go: the README's benchmark configs and train.py runs, then a table (scripts/gpu_summary.py).
# Run on a CUDA machine where warp-lang imports (README, "Running on a CUDA machine"). Usage:
#   bash scripts/gpu_session.sh OUT_DIR bench|train|ablate|rgb|mix|mixwide|mixremain|mixteacher|heades|main|ttq
#     [ITERATIONS]
#     [train.py args, or python -m gennbv_warp.head_es args for heades...]
# bench: the README's configs, grey and RGB; ablate: one observation source each; rgb: RGB frames only (Scan-RL's
# representation); mix: from scratch on the mixture of the three training families (the shipped policy's run);
# mixwide: the same with 90-degree orbit steps flown along their arcs; mixremain: mixwide paid by the remaining-coverage
# reward on the scanned CR; mixteacher: mixremain with the ground-truth teacher's labels and loss (TEACHER_ENVS, 1024;
# TEACHER_COEF, 1; TEACHER_TARGET, label; TEACHER_WEIGHT, flag);
# heades: ITERATIONS generations of evolution strategies on the shipped policy's head (python -m gennbv_warp.head_es,
# snapshots in OUT_DIR/head_es); ttq: quality against wall-clock minutes (python -m gennbv_warp.quality_curve).
# Training runs keep their last checkpoint and up to KEEP (4) earlier 50-iteration snapshots (SNAPSHOTS="150 300":
# exactly those iterations instead) as OUT_DIR/snapshots_<name>/model_<it>.pt (policy only, ~8.5 MB each), a folder
# quality_curve scores and picks from: python -m gennbv_warp.quality_curve OUT_DIR/snapshots_<name>
# --scenes houses-val,structures-val,zeroad-val --test houses-test,structures-test,zeroad-test
set -u
out=${1:?OUT_DIR}; what=${2:-bench}; iters=${3:-40}; shift $(( $# < 3 ? $# : 3 ))
mkdir -p "$out"
export PYTHONUNBUFFERED=1
train() {  # name, extra train.py args...
  local name=$1; shift
  python train.py --task nbv_houses --num_envs 4096 --max_iterations "$iters" --headless \
    --log_root "$out/logs" --run_name "$name" "$@" 2>&1 | grep -v -i "warning" > "$out/train_$name.log"
  grep "^\[it" "$out/train_$name.log" | tail -n 2
  grep -i -A3 "error\|traceback" "$out/train_$name.log" | head -n 20
  local last; last=$(ls -t "$out"/logs/*/*"$name"/model_*.pt 2>/dev/null | head -n 1)
  # the last, and snapshots every 50 iterations from 50 on (the last KEEP of them), to pick the best by evaluation
  local snap it
  local keep=$(( ${KEEP:-4} + 1 )); [ -n "${SNAPSHOTS:-}" ] && keep=100000
  for snap in $(ls "$out"/logs/*/*"$name"/model_*.pt 2>/dev/null | awk -F'model_' '{print $NF+0, $0}' | sort -n | cut -d' ' -f2- | tail -n "$keep"); do
    it=$(basename "$snap" .pt); it=${it#model_}
    if [ "$snap" != "$last" ]; then
      if [ -n "${SNAPSHOTS:-}" ]; then [[ " $SNAPSHOTS " == *" $it "* ]] || continue
      else [ "$it" -gt 0 ] && [ $((it % 50)) -eq 0 ] || continue; fi
    fi
    mkdir -p "$out/snapshots_$name"
    python -m gennbv_warp.checkpoint policy "$snap" "$out/snapshots_$name/model_$it.pt"
  done
}
bench() { python -m gennbv_warp.bench --device cuda "$@" 2>&1 | grep -v "^Module\|^Warp\|^   "; }
case $what in
  bench)
    bench --num_envs 4096 --res 64 --json "$out/bench_4096_64.json"
    bench --num_envs 256 --res 400 --json "$out/bench_256_400.json"
    bench --num_envs 16384 --res 64 --json "$out/bench_16384_64.json" | tail -n 5
    bench --num_envs 4096 --res 64 --color rgb --json "$out/bench_4096_64_rgb.json" | tail -n 5
    bench --num_envs 256 --res 400 --color rgb --json "$out/bench_256_400_rgb.json" | tail -n 5
    bench --num_envs 4096 --res 64 --move_waypoints 4 --parts --no-per_ray_reference --json "$out/bench_4096_64_via4.json" | tail -n 16
    # the walks without atomics, the marking without fine voxels, both in 4 x 8 tiles, the one-thread collision test,
    # the cast row-major and without the frame ring (--parts)
    bench --num_envs 4096 --res 64 --parts --no-per_ray_reference --json "$out/bench_4096_64_parts.json" | tail -n 16
    bench --num_envs 256 --res 400 --parts --no-per_ray_reference --json "$out/bench_256_400_parts.json" | tail -n 16
    # the step before row 20 (docs/performance.md): row-major casts, one thread a move in the collision test
    bench --num_envs 4096 --res 64 --no-cast_tiles --collision_pieces 1 --no-per_ray_reference \
      --json "$out/bench_4096_64_old.json" | tail -n 12
    bench --num_envs 256 --res 400 --no-cast_tiles --collision_pieces 1 --no-per_ray_reference \
      --json "$out/bench_256_400_old.json" | tail -n 12
    for b in sah lbvh; do  # SimCfg.bvh_constructor against the CUDA default, cubql
      bench --num_envs 4096 --res 64 --bvh $b --no-per_ray_reference --json "$out/bench_4096_64_$b.json" | tail -n 5
    done
    ;;
  train) train all "$@" ;;
  ablate)
    train grid_only --set observations.use_frames=false --set observations.use_poses=false "$@"
    train frames_only --set observations.use_grid=false --set observations.use_poses=false "$@"
    train poses_only --set observations.use_grid=false --set observations.use_frames=false "$@"
    ;;
  rgb) train rgb_frames_only --set observations.use_grid=false --set observations.use_poses=false \
         --set observations.frames=rgb "$@" ;;
  mix) train mix --scenes houses-train:0.4,structures-train:0.3,zeroad-train:0.3 --num_scenes 256 "$@" ;;
  mixwide)  # the mixture with 90-degree orbit steps flown along their arcs (docs/training.md, "A wider azimuth step")
    train mix_wide --scenes houses-train:0.4,structures-train:0.3,zeroad-train:0.3 --num_scenes 256 \
      --set actions.orbit_step=1.5707963267948966 --set sim.move_waypoints=4 "$@" ;;
  mixremain)  # mixwide with the reward of the shipped policy's last fine-tune (docs/training.md, "Eighth session")
    train mix_remain --scenes houses-train:0.4,structures-train:0.3,zeroad-train:0.3 --num_scenes 256 \
      --set actions.orbit_step=1.5707963267948966 --set sim.move_waypoints=4 --set sim.coverage_metric=scanned \
      --set rewards.scales.coverage=0 --set rewards.scales.remaining_coverage=10 "$@" ;;
  mixteacher)  # mixremain plus the ground-truth teacher (docs/training.md, "Tenth session"); TEACHER_COEF (1)
    train mix_teacher --scenes houses-train:0.4,structures-train:0.3,zeroad-train:0.3 --num_scenes 256 \
      --set actions.orbit_step=1.5707963267948966 --set sim.move_waypoints=4 --set sim.coverage_metric=scanned \
      --set rewards.scales.coverage=0 --set rewards.scales.remaining_coverage=10 \
      --set teacher.envs=${TEACHER_ENVS:-1024} --set algorithm.teacher_coef=${TEACHER_COEF:-1} \
      --set algorithm.teacher_target=${TEACHER_TARGET:-label} \
      --set algorithm.teacher_weight=${TEACHER_WEIGHT:-flag} "$@" ;;
  heades)  # docs/training.md, "Twenty-third session"; score the snapshots with quality_curve OUT_DIR/head_es
    python -m gennbv_warp.head_es --checkpoint checkpoints/nbv_houses.pt --out "$out/head_es" --generations "$iters" \
      --device cuda "$@" 2>&1 | tail -n 2 ;;
  main) train main "$@" ;;
  ttq)  # time to quality: the defaults with a snapshot every 25 iterations, each scored on houses-val
    train ttq --set save_interval=25 "$@"
    python -m gennbv_warp.quality_curve "$(ls -d "$out"/logs/*/*_ttq | tail -n 1)" --device cuda --test houses-test \
      --out "$out/quality_ttq" ;;
esac
python scripts/gpu_summary.py "$out" | tee "$out/summary.txt"
# logs without the full checkpoints, in one file that is easy to copy off the machine
tar czf "$out/logs_$what.tgz" --exclude='*.pt' -C "$out" logs $(cd "$out" && ls train_*.log 2>/dev/null) 2>/dev/null
rm -rf "$out/logs" "$out"/train_*.log
