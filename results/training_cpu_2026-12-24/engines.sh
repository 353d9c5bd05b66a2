# Paper-scale block Task 2 training per engine on this machine: the first run with an empty cache
# directory (compilation, the saved programs and the native kernel's build), then WARM runs with
# it. Run from the repository root with its .venv: WARM=2 bash results/training_cpu_2026-12-24/engines.sh
for engine in ${ENGINES:-native native_loop mjx}; do
  cache=$(mktemp -d)
  for run in cold $(seq -s' ' -f 'warm%g' 1 ${WARM:-2}); do
    d=/tmp/engine_runs/$engine-$run; rm -rf $d; mkdir -p /tmp/engine_runs
    s=$(date +%s.%N)
    IMOGIC_JAX_CACHE=$cache .venv/bin/python -m experiments.train task=block_task2 video=false figures=false \
      backend=$engine hydra.run.dir=$d > $d.log 2>&1
    e=$(date +%s.%N)
    python3 -c "import json; s=json.load(open('$d/summary.json')); print('$(date +%H:%M)', '$engine', '$run', 'process', round($e-$s,2), 'training', round(s['training_wall_s'],2), 'loop', round(s['loop_wall_s'],2), 'wall', round(s['wall_s'],2))"
  done
  rm -rf $cache
done
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
