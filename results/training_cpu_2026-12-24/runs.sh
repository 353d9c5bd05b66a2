# Warm paper-scale block Task 2 trainings of this checkout, one after another; run from the
# repository root with its .venv: RUNS=5 bash results/training_cpu_2026-12-24/runs.sh
for i in $(seq 1 ${RUNS:-5}); do
  d=/tmp/training_runs/$i; rm -rf $d; mkdir -p /tmp/training_runs
  s=$(date +%s.%N)
  .venv/bin/python -m experiments.train task=block_task2 video=false figures=false backend=native hydra.run.dir=$d > $d.log 2>&1
  e=$(date +%s.%N)
  python3 -c "import json; s=json.load(open('$d/summary.json')); print('$(date +%H:%M)', $i, 'process', round($e-$s,2), 'training', round(s['training_wall_s'],2), 'loop', round(s['loop_wall_s'],2), 'wall', round(s['wall_s'],2))"
done
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
