#!/usr/bin/env bash
# The GPU measurements of BENCHMARKS.md in one lease of the device tool (one NVIDIA GPU, no network).
#
# Here (with network), from the repo root, once per checkout:
#   bash benchmarks/gpu_lease.sh prepare     # wheels -> .whl/, the peer's scripts -> .peer/, bdb140f's sim/ -> .base/
# There (device tool `run`, carry [".whl", ".peer", ".base"]):
#   STEPS="info train envvec peer fused19" DEADLINE_S=560 bash benchmarks/gpu_lease.sh
# Steps: info (card, versions); train (benchmarks/train_jax.py, ppo_jax on the GPU, first and
# second run per seed, SEEDS="0 1 2"); envvec (make_vec at 1M envs, ours); peer (the peer's
# make_vec at 131k and 1M envs, crazyflow 0.4.0 with casadi stubbed); fused19 (fused step(10) at
# 2**20 worlds, bdb140f's sim and this one, alternating: issue #19's before/after); compile (the
# fused kernel's first compile per configuration); profile (step_cost at 1M worlds). Records go to
# $OUT. Each step gets what is left of DEADLINE_S; a step that would start with < 30 s left is skipped.
set -u
if [ "${1:-}" = prepare ]; then
  set -e
  grep -qx '/.whl/' .git/info/exclude || printf '/.whl/\n/.peer/\n/.base/\n' >> .git/info/exclude
  mkdir -p .whl .peer .base
  # The card's image has JAX, PyTorch, NumPy, SciPy, Pillow, PyYAML and tqdm; the rest travels (~57 MB).
  for p in absl-py array-api-compat array-api-extra cloudpickle contourpy crazyflow==0.4.0 \
      cycler etils farama-notifications flax fonttools glfw gymnasium hydra-core imageio kiwisolver markdown-it-py \
      matplotlib mdurl ml-collections msgpack mujoco mujoco-core mujoco-mjx omegaconf==2.3.1 optax packaging pettingzoo \
      pygments pyopengl pyparsing python-dateutil rich six stable-baselines3 treescope trimesh typing-extensions; do
    python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
      --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
      --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d .whl "$p"
  done
  # Hydra 1.3's grammar needs the antlr4 runtime 4.9.3, which is published as an sdist only.
  python3 -m pip wheel -q --no-deps -w .whl antlr4-python3-runtime==4.9.3
  cp -r ../shared/peer/. .peer/
  git archive bdb140f sim | tar -x -C .base
  du -sh .whl .peer .base
  exit 0
fi
T0=$(date +%s)
DEADLINE_S=${DEADLINE_S:-560}
left() { echo $(( DEADLINE_S - ($(date +%s) - T0) )); }
python3 -m pip install -q --no-index --no-deps --no-cache-dir --upgrade --target /tmp/site .whl/*.whl \
  >/tmp/pip.log 2>&1 || { tail -5 /tmp/pip.log; exit 1; }
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
mkdir -p "$OUT"
for s in ${STEPS:-info}; do
  L=$(left); echo "=== $s (left ${L}s) $(date +%T)"; [ "$L" -lt 30 ] && { echo "skip $s: no time"; continue; }
  case $s in
    info) nvidia-smi -L; python3 -c "import jax, mujoco, gymnasium; print(jax.__version__, jax.devices(), mujoco.__version__, gymnasium.__version__)";;
    train) timeout $((L-10)) python3 benchmarks/train_jax.py --agents ppo_jax --seeds ${SEEDS:-0 1 2} --cache first-second \
        -- ++env.kwargs.device=gpu 2>&1 | tee "$OUT/train_jax_gpu.txt";;
    envvec) timeout $((L-10)) python3 benchmarks/gpu_bench.py $((L-20)) --quick --control none 2>&1 | tee "$OUT/envvec_ours.jsonl";;
    peer) PYTHONPATH=.peer/casadi_stub:/tmp/site timeout $((L-10)) python3 -c "
import json, sys; sys.path.insert(0, '.peer'); import crazyflow_bench as cb; cb._quiet_import_crazyflow()
import jax; print(json.dumps({'bench': 'env', 'jax': jax.__version__, 'devices': [str(d) for d in jax.devices()]}))
for n in [131072, 1048576]:
    try: r = cb.bench_gym('DroneReachPos-v0', n, env_kwargs={'device': 'gpu'})
    except Exception as e: r = {'bench': 'gym_vec', 'num_envs': n, 'error': repr(e)[:300]}
    print(json.dumps(r), flush=True)
" 2>&1 | tee "$OUT/envvec_peer.jsonl";;
    fused19) for tree in base new base new; do
        L=$(left); [ "$L" -lt 120 ] && { echo "fused19: stop, ${L}s left"; break; }
        P=.:/tmp/site; [ $tree = base ] && P=.base:/tmp/site
        echo "--- $tree"; PYTHONPATH=$P timeout $((L-15)) python3 benchmarks/fused_check.py throughput 2>&1 \
          | sed "s/^{/{\"tree\": \"$tree\", /" | tee -a "$OUT/fused19.jsonl"; done;;
    compile) PYTHONPATH=.:/tmp/site timeout $((L-10)) python3 benchmarks/fused_check.py compile 2>&1 | tee "$OUT/fused_compile.jsonl";;
    profile) timeout $((L-10)) python3 benchmarks/step_cost.py --device gpu --worlds 1048576 2>&1 | tee "$OUT/step_cost.txt";;
    *) echo "unknown step $s";;
  esac
done
echo "=== done $(date +%T), $(( $(date +%s) - T0 )) s"
