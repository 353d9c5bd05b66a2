# run from the repository root
for i in 1 2 3 4 5; do
  for b in native native_loop; do
    d=runs/$b-$i; rm -rf $d
    s=$(date +%s.%N)
    .venv/bin/python -m experiments.train task=block_task2 video=false figures=false backend=$b hydra.run.dir=$d > $d.log 2>&1
    e=$(date +%s.%N)
    python3 -c "import json; s=json.load(open('$d/summary.json')); print('$b', $i, 'process', round($e-$s,2), 'training', round(s['training_wall_s'],2), 'loop', round(s['loop_wall_s'],2), 'wall', round(s['wall_s'],2))"
  done
done
