#!/usr/bin/env bash
# The measurements of the GPU campaign, one section per device call, results under $OUT (at most 8 files
# come back). On the lent machine, after the three Warp staging calls (../shared/gpu/README.md) and with
# the project wheel carried (.whl-proj; gpu_session.sh installs it and checks it matches the tree):
#   source /tmp/gpu-stage/install.sh && bash benchmarks/gpu_campaign.sh <section>
# Sections:
#   bench      bench_step: the dam-break-size resting block and the collapse, all six combinations,
#              default and legacy (sphbench 0.1) solver settings side by side; the collapse at three
#              resolutions (scaling); IISPH with SPlisHSPlasH's stopping error
#   bulk       no_motion_bulk, all six, default settings, one process at a time (bulk_legacy: legacy)
#   catalogue  tangential_bulk and normal_single (all six), corner_bulk (DFSPH+PM, IISPH+PM), as processes
#   batch      benchmarks/batch_worlds.py (961 impacts against one; planar variants batched against one
#              at a time)
#   peer       SPlisHSPlasH's DFSPH and IISPH on the same collapse, on the machine's cores
#   peer_half  SPlisHSPlasH's IISPH at half the tolerance (its error reads half the residual: like for
#              like with sphbench's), then sphbench's IISPH with its own and with SPlisHSPlasH's error
#   profile    where normal_single's 961-world batch spends its time: host functions, then device time per
#              kernel (graph off, contact phase shortened)
#   lanes_min  DFSPH+PM collapse only, lanes 1/32 x error sum strided/blocks x particle order scene/cells
#   order      particles in scene order against cell (Morton) order, the collapse at 111k and 1.17M
#   kernels    numerics.lanes 1, 32 and error_sum strided, blocks side by side (collapse at 13k and 111k); the collapse's step per part
#              and per kernel, DFSPH+PM and IISPH+PM
#   batch_normal  normal_single's 961 impacts against one, and the bare dam-break step
#   priority   for a machine had late with little device time: batch_normal and the bare dam-break step, then stress_normal, then
#              lanes_min, each under its own time limit so that what finished comes back (one call)
#   batch_normal_kernels  the same, then the 961-world batch's device time per kernel
#   corner_bulk   corner_bulk, DFSPH+PM, the default protocol
#   corner_bulk_dfsph, corner_bulk_iisph  corner_bulk with PM, PB and MLS under one solver, one process at
#              a time (three full dam breaks fit one device call)
#   dambreak   corner_bulk with DFSPH+PM at the default protocol (relaxation, 11 s of flow), beside the bare
#              step of the same particle count (recording cost)
#   stress_normal  the normal_single part of stress_gpu alone
#   stress_gpu stress maps on the GPU over the time step: no_motion_bulk (reusing the bulk section's
#              default runs at dt = 1 ms when run after it) and normal_single (961 worlds), all six
#   scaling    sweep_scaling.py: 1, 2, 4 CPU-core workers, then 1, 2, 4 processes on the GPU
#   small      tangential_bulk, normal_sheet, normal_bulk, corner_single, corner_sheet: all six, wall times
#   stress_cpu stress maps on the machine's CPU cores (small planar scenes are launch-bound on a GPU):
#              no-motion, tangential and normal single/sheet over dt with bisection; no_motion_sheet
#              over jitter x dt; then the sweep's wall time with 1, 2 and 4 workers (CPU and GPU)
# Every run store is packed without frames (benchmarks/pack_store.py) into $OUT.
set -uo pipefail
: "${OUT:?OUT must name the folder whose files come back}"
cd "$(dirname "$0")/.."
section=${1:?section: priority, peer_half, order, lanes_min, kernels, bench, bulk, bulk_legacy, catalogue, batch, peer, profile, dambreak, kernels, batch_normal, batch_normal_kernels, corner_bulk, corner_bulk_dfsph, corner_bulk_iisph, stress_normal, stress_gpu, scaling, small or stress_cpu}
LEGACY=(--set dfsph.formulation=kappa --set dfsph.warm_start=false --set dfsph.density_min_iterations=2
        --set dfsph.divergence_min_iterations=1 --set iisph.min_iterations=2 --set mls.diagonal_factor=1)
session() { bash benchmarks/gpu_session.sh "$@"; }
case "$section" in
  bench)
    session "python benchmarks/bench_step.py --device cuda:0 --sizes dambreak,collapse --graph on \
      --behaviour default,legacy --out $OUT/bench.json > $OUT/bench.txt 2>&1; tail -32 $OUT/bench.txt" \
      "python benchmarks/bench_step.py --device cuda:0 --sizes collapse_small,collapse_large --solvers dfsph,iisph \
      --boundaries pm --graph on --out $OUT/scaling.json > $OUT/scaling.txt 2>&1; tail -8 $OUT/scaling.txt" \
      "python benchmarks/bench_step.py --device cuda:0 --sizes collapse --solvers iisph --boundaries pm,pb,mls \
      --graph on --behaviour signed_error --out $OUT/signed.json > $OUT/signed.txt 2>&1; tail -6 $OUT/signed.txt"
    ;;
  bulk)  # one process at a time: 12 launch-bound processes on one H100 ran at 76-123 steps/s each (560 s)
    session "python benchmarks/run_catalogue.py --exp no_motion_bulk --device cuda:0 --jobs 1 --out /tmp/store \
      --json $OUT/bulk_default.json > $OUT/bulk_default.log 2>&1; tail -7 $OUT/bulk_default.log" \
      "python benchmarks/pack_store.py /tmp/store $OUT/store_bulk.tar.gz"
    ;;
  bulk_legacy)
    session "python benchmarks/run_catalogue.py --exp no_motion_bulk --device cuda:0 --jobs 1 --out /tmp/store_legacy \
      --json $OUT/bulk_legacy.json ${LEGACY[*]} > $OUT/bulk_legacy.log 2>&1; tail -7 $OUT/bulk_legacy.log"
    ;;
  stress_normal)  # the stress map of normal_single (961 worlds per point) over the time step, all six
    session "python -m sphbench stress --exp normal_single --boundaries pm,pb,mls --axis dt=0.001,0.002,0.004,0.008 --device cuda:0 \
      --workers 1 --out /tmp/store --yes --json > $OUT/stress_normal.json \
      2> $OUT/stress_normal.log; tail -12 $OUT/stress_normal.log" \
      "tar czf $OUT/stress_normal_map.tar.gz -C /tmp/store _stress"
    ;;
  stress_gpu)  # normal_single first (cheap); no_motion_bulk with its relaxation capped at 10 s
    session "python -m sphbench stress --exp normal_single --boundaries pm,pb,mls --axis dt=0.001,0.002,0.004,0.008 --device cuda:0 \
      --workers 1 --out /tmp/store --yes --json > $OUT/stress_normal.json \
      2> $OUT/stress_normal.log; tail -12 $OUT/stress_normal.log" \
      "python -m sphbench stress --exp no_motion_bulk --boundaries pm,pb,mls --axis dt=0.001,0.002,0.004,0.008 --device cuda:0 \
      --workers 1 --set relaxation.max_time=10 --capped-ok --out /tmp/store --yes --json > $OUT/stress_bulk.json \
      2> $OUT/stress_bulk.log; tail -12 $OUT/stress_bulk.log" \
      "tar czf $OUT/stress_gpu_maps.tar.gz -C /tmp/store _stress"
    ;;
  scaling)  # sweep wall time with 1, 2 and 4 local workers: CPU-core workers, then processes sharing the GPU
    session "python benchmarks/sweep_scaling.py --workers 1,2,4 --sim-time 4 --out $OUT/sweep_scaling.json | tail -6" \
      "python benchmarks/sweep_scaling.py --device cuda:0 --workers 1,2,4 --sim-time 4 \
      --out $OUT/sweep_scaling_gpu.json | tail -6"
    ;;
  small)  # the catalogue's smaller new experiments, all six combinations, one process at a time
    session "python benchmarks/run_catalogue.py --exp tangential_bulk,normal_sheet,normal_bulk,corner_single,corner_sheet \
      --device cuda:0 --jobs 1 --out /tmp/store --json $OUT/catalogue_small.json | tail -32"
    ;;
  stress_cpu)
    W=$(nproc)
    session "python -m sphbench stress --exp no_motion_single,no_motion_sheet,tangential_single,tangential_sheet,normal_sheet --boundaries pm,pb,mls \
      --variants generic,ring1 --axis dt=0.001,0.002,0.004,0.007,0.01 --bisect dt --bisect-steps 4 --device cpu \
      --workers $W --set relaxation.max_time=20 --capped-ok --out /tmp/store_cpu --yes --json \
      > $OUT/stress_planar.json 2> $OUT/stress_planar.log; tail -40 $OUT/stress_planar.log" \
      "python -m sphbench stress --exp no_motion_sheet --boundaries pm,pb,mls --variants ring1 --axis jitter=0,0.1,0.2,0.3,0.4 \
      --axis dt=0.001,0.004 --device cpu --workers $W --set relaxation.max_time=20 --capped-ok --out /tmp/store_cpu \
      --yes --json > $OUT/stress_jitter.json 2> $OUT/stress_jitter.log; \
      tail -14 $OUT/stress_jitter.log" \
      "tar czf $OUT/stress_cpu_maps.tar.gz -C /tmp/store_cpu _stress" \
      "python benchmarks/sweep_scaling.py --workers 1,2,4 --sim-time 4 --out $OUT/sweep_scaling.json > /dev/null \
      && python benchmarks/sweep_scaling.py --device cuda:0 --workers 1,2,4 --sim-time 4 \
      --out $OUT/sweep_scaling_gpu.json | tail -8"
    ;;
  catalogue)
    session "python benchmarks/run_catalogue.py --exp tangential_bulk,normal_single --device cuda:0 --jobs 1 \
      --out /tmp/store --json $OUT/catalogue.json" \
      "python benchmarks/run_catalogue.py --exp corner_bulk --solvers dfsph,iisph --boundaries pm --device cuda:0 \
      --jobs 2 --out /tmp/store --json $OUT/corner_bulk.json" \
      "python benchmarks/pack_store.py /tmp/store $OUT/store.tar.gz"
    ;;
  profile)
    session "python benchmarks/profile_run.py --exp normal_single --device cuda:0 > $OUT/profile_normal_single.txt 2>&1; \
      head -45 $OUT/profile_normal_single.txt" \
      "python benchmarks/profile_run.py --exp normal_single --device cuda:0 --kernels --top 30 \
      --set normal_single.contact_time=0.2 > $OUT/profile_normal_single_kernels.txt 2>&1; \
      head -36 $OUT/profile_normal_single_kernels.txt"
    ;;
  lanes_min)  # the smallest comparison: DFSPH+PM collapse, lanes 1/32 x error sum strided/blocks x particle
              # order scene/cells (8 cases)
    session "python benchmarks/bench_step.py --device cuda:0 --sizes collapse --solvers dfsph --boundaries pm \
      --graph on --lanes 1,32 --error-sum strided,blocks --order scene,cells --out $OUT/lanes_min.json \
      > $OUT/lanes_min.txt 2>&1; tail -12 $OUT/lanes_min.txt"
    ;;
  order)  # particles in the scene's order against cell (Morton) order: the collapse at 111k and 1.17M, DFSPH+PM
    session "python benchmarks/bench_step.py --device cuda:0 --sizes collapse,collapse_large --solvers dfsph \
      --boundaries pm --graph on --order scene,cells,scene,cells --out $OUT/order.json > $OUT/order.txt 2>&1; \
      tail -12 $OUT/order.txt"
    ;;
  kernels)  # one thread per particle against one block of 32 or 64 per particle in the sweeps, side by side;
            # then where the collapse's step goes, kernel by kernel (eager, Warp's activity timing)
    session "python benchmarks/bench_step.py --device cuda:0 --sizes collapse_small,collapse --solvers dfsph,iisph \
      --boundaries pm --graph on --lanes 1,32 --error-sum strided,blocks --out $OUT/lanes.json > $OUT/lanes.txt 2>&1; tail -22 $OUT/lanes.txt" \
      "python benchmarks/bench_step.py --device cuda:0 --sizes collapse --solvers dfsph,iisph --boundaries pm \
      --graph off --steps 50 --lanes 1,32 --order scene,cells --split --out $OUT/kernels_collapse.json > $OUT/kernels_collapse.txt 2>&1; \
      tail -90 $OUT/kernels_collapse.txt"
    ;;
  priority)
    session "timeout 150 python benchmarks/batch_worlds.py --device cuda:0 --solver dfsph --boundary pm --skip-planar \
      --out $OUT/batch_normal.json" \
      "timeout 60 python benchmarks/bench_step.py --device cuda:0 --sizes dambreak --solvers dfsph --boundaries pm \
      --graph on --out $OUT/bench_dambreak.json > $OUT/bench_dambreak.txt 2>&1; tail -4 $OUT/bench_dambreak.txt" \
      "timeout 210 python -m sphbench stress --exp normal_single --boundaries pm,pb,mls \
      --axis dt=0.001,0.002,0.004,0.008 --device cuda:0 --workers 1 --out /tmp/store --yes --json \
      > $OUT/stress_normal.json 2> $OUT/stress_normal.log; tail -12 $OUT/stress_normal.log" \
      "timeout 150 python benchmarks/bench_step.py --device cuda:0 --sizes collapse --solvers dfsph --boundaries pm \
      --graph on --lanes 1,32 --error-sum strided,blocks --order scene,cells --out $OUT/lanes_min.json \
      > $OUT/lanes_min.txt 2>&1; tail -12 $OUT/lanes_min.txt"
    ;;
  batch_normal|batch_normal_kernels)  # normal_single only, and the bare dam-break step (the recording cost's reference)
    extra=()
    [ "$section" = batch_normal_kernels ] && extra=("python benchmarks/profile_run.py --exp normal_single --device cuda:0 \
      --kernels --top 30 --set normal_single.contact_time=0.2 > $OUT/profile_normal_single_kernels.txt 2>&1; \
      head -40 $OUT/profile_normal_single_kernels.txt")
    session "python benchmarks/batch_worlds.py --device cuda:0 --solver dfsph --boundary pm --skip-planar \
      --out $OUT/batch_normal.json" \
      "python benchmarks/bench_step.py --device cuda:0 --sizes dambreak --solvers dfsph --boundaries pm --graph on \
      --out $OUT/bench_dambreak.json > $OUT/bench_dambreak.txt 2>&1; tail -4 $OUT/bench_dambreak.txt" "${extra[@]}"
    ;;
  corner_bulk)  # the default protocol, DFSPH+PM
    session "python -m sphbench run --exp corner_bulk --solver dfsph --boundary pm --device cuda:0 --out /tmp/store \
      --quiet --json > $OUT/corner_bulk_dfsph_pm.json 2> $OUT/corner_bulk_dfsph_pm.log; tail -3 $OUT/corner_bulk_dfsph_pm.log; \
      python -c \"import json; d = json.load(open('$OUT/corner_bulk_dfsph_pm.json')); \
      print({k: d[k] for k in ('status', 'unstable_reason', 'steps', 'wall_time_s', 'removed_particles')})\"" \
      "python benchmarks/pack_store.py /tmp/store $OUT/store_corner_bulk.tar.gz"
    ;;
  corner_bulk_dfsph|corner_bulk_iisph)
    solver=${section#corner_bulk_}
    session "python benchmarks/run_catalogue.py --exp corner_bulk --solvers $solver --device cuda:0 --jobs 1 \
      --out /tmp/store --json $OUT/corner_bulk_$solver.json | tail -5" \
      "python benchmarks/pack_store.py /tmp/store $OUT/store_corner_bulk_$solver.tar.gz"
    ;;
  dambreak)
    session "python -m sphbench run --exp corner_bulk --solver dfsph --boundary pm --device cuda:0 --out /tmp/store \
      --quiet --json > $OUT/corner_bulk_dfsph_pm.json 2> $OUT/corner_bulk_dfsph_pm.log; tail -3 $OUT/corner_bulk_dfsph_pm.log; \
      python -c \"import json; d = json.load(open('$OUT/corner_bulk_dfsph_pm.json')); \
      print({k: d[k] for k in ('status', 'unstable_reason', 'steps', 'wall_time_s', 'removed_particles')})\"" \
      "python benchmarks/bench_step.py --device cuda:0 --sizes dambreak --solvers dfsph --boundaries pm --graph on \
      --out $OUT/bench_dambreak.json > $OUT/bench_dambreak.txt 2>&1; tail -4 $OUT/bench_dambreak.txt" \
      "python benchmarks/pack_store.py /tmp/store $OUT/store_dambreak.tar.gz"
    ;;
  batch)
    session "python benchmarks/profile_run.py --exp normal_single --device cuda:0 > $OUT/profile_normal_single.txt 2>&1; \
      head -30 $OUT/profile_normal_single.txt" \
      "python benchmarks/batch_worlds.py --device cuda:0 --solver dfsph --boundary pm --set max_time=20 \
      --out $OUT/batch.json"
    ;;
  peer)
    session "true" || exit 1  # installs the project into /tmp/proj: the peer script imports sphbench
    for f in .gl/*.deb; do dpkg -x "$f" /; done; ldconfig
    python3 -m pip install -q --no-index --no-deps --target /tmp/sph .sphw/pysplishsplash-*-cp312-*.whl
    PYTHONPATH=/tmp/sph:/tmp/proj:${PYTHONPATH:-} LD_PRELOAD=/lib/x86_64-linux-gnu/libGLdispatch.so.0 \
      OMP_NUM_THREADS=$(nproc) PYTHONUNBUFFERED=1 timeout 540 python3 benchmarks/splishsplash_dambreak.py \
      --radius 0.0115 --methods dfsph,iisph --steps 300 --warmup 10 --workdir /tmp/sph-work \
      --out "$OUT/splishsplash.json" > "$OUT/splishsplash.txt" 2>&1
    tail -20 "$OUT/splishsplash.txt"
    ;;
  peer_half)  # like for like: SPlisHSPlasH's IISPH reads half the residual, so at half its tolerance it stops
              # where sphbench's signed form does at the full one
    session "true" || exit 1  # installs the project into /tmp/proj: the peer script imports sphbench
    for f in .gl/*.deb; do dpkg -x "$f" /; done; ldconfig
    python3 -m pip install -q --no-index --no-deps --target /tmp/sph .sphw/pysplishsplash-*-cp312-*.whl
    PYTHONPATH=/tmp/sph:/tmp/proj:${PYTHONPATH:-} LD_PRELOAD=/lib/x86_64-linux-gnu/libGLdispatch.so.0 \
      OMP_NUM_THREADS=$(nproc) PYTHONUNBUFFERED=1 timeout 400 python3 benchmarks/splishsplash_dambreak.py \
      --radius 0.0115 --methods iisph --max-error 5e-5 --steps 300 --warmup 10 --workdir /tmp/sph-work \
      --out "$OUT/splishsplash_half.json" > "$OUT/splishsplash_half.txt" 2>&1
    tail -6 "$OUT/splishsplash_half.txt"
    session "python benchmarks/bench_step.py --device cuda:0 --sizes collapse --solvers iisph --boundaries pm,pb,mls \
      --graph on --behaviour default,legacy,signed_error,splishsplash_error --out $OUT/iisph_errors.json > $OUT/iisph_errors.txt 2>&1; \
      tail -16 $OUT/iisph_errors.txt"
    ;;
  *)
    echo "unknown section $section" >&2; exit 2 ;;
esac
