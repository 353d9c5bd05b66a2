# Warm paper-scale block Task 2 trainings, the library before (commit abb781a, a worktree in
# $OLD) and after (this checkout) alternated; run from the repository root with its .venv.
OLD=${OLD:?a worktree of the earlier commit}
ROOT=$PWD
for i in $(seq 1 ${PAIRS:-5}); do
  for b in old new; do
    if [ $b = old ]; then src=$OLD; else src=$PWD; fi
    d=/tmp/pairs/$b-$i; rm -rf $d; mkdir -p /tmp/pairs
    s=$(date +%s.%N)
    (cd $src && PYTHONPATH=$src $ROOT/.venv/bin/python -m experiments.train task=block_task2 video=false figures=false backend=native hydra.run.dir=$d > $d.log 2>&1)
    e=$(date +%s.%N)
    python3 -c "import json; s=json.load(open('$d/summary.json')); print('$b', $i, 'process', round($e-$s,2), 'training', round(s['training_wall_s'],2), 'loop', round(s['loop_wall_s'],2), 'wall', round(s['wall_s'],2))"
  done
done
