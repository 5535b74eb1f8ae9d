#!/bin/bash
# klane train on SLURM: N nodes x G GPUs, one torchrun per node (srun), the rendezvous on the first node.
# Requeued after a preemption or node failure (--requeue; scontrol requeue JOBID by hand), or restarted by torchrun
# after a rank died, the same command continues the run
# from its last complete checkpoint: --resume auto. Submit with:  sbatch examples/slurm/train.sbatch
# Everything below the #SBATCH lines is plain bash: change the config, paths and sizes to yours.
#SBATCH --job-name=klane-t3
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --gpus-per-node=8
#SBATCH --cpus-per-task=32
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --output=slurm-%x-%j.out

set -euo pipefail

CONFIG=${CONFIG:-proj28-gfc-t3}
DATA=${DATA:-/data/KLane}          # on a file system every node sees
RUN=${RUN:-runs/${SLURM_JOB_NAME}}  # the same folder on every (re)start: --resume auto finds it again
CACHE=${CACHE:-/nfs/cache/klane-inputs}  # optional: filled ahead by `klane cache --shard I/N` (see below)
GPUS=${SLURM_GPUS_ON_NODE:-8}
EXTRA=${KLANE_ARGS:-}               # more klane train options, e.g. "--set train.lr=3e-4 --plugin mypkg"

# The rendezvous: the first node of the allocation, a port free there (the job id keeps two jobs on one node apart).
HEAD=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
PORT=$((29500 + SLURM_JOB_ID % 20000))

echo "klane: ${SLURM_JOB_NUM_NODES} nodes x ${GPUS} GPUs, rendezvous ${HEAD}:${PORT}, restart ${SLURM_RESTART_COUNT:-0}"

srun --kill-on-bad-exit=1 torchrun \
    --nnodes "$SLURM_JOB_NUM_NODES" \
    --nproc-per-node "$GPUS" \
    --rdzv-backend c10d \
    --rdzv-endpoint "${HEAD}:${PORT}" \
    --rdzv-id "klane-${SLURM_JOB_ID}" \
    --max-restarts 3 \
    -m klane train --config "$CONFIG" --data-root "$DATA" --out "$RUN" --cache-dir "$CACHE" \
    --resume auto --dist-timeout 3600 --no-progress $EXTRA

# Fill the input cache first, one array task per shard (each parses and projects a quarter of the frames):
#   sbatch --array=0-3 --wrap 'klane cache --data-root /data/KLane --cache-dir /nfs/cache/klane-inputs \
#       --shard ${SLURM_ARRAY_TASK_ID}/4 --workers 8 --no-progress'
