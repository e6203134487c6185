#!/bin/bash
# Prepare RAW as N shards, one SLURM array task per shard (docs/data.md#preparing-on-many-machines).
#
#   jid=$(sbatch --parsable --array=0-15 launch/prepare_shards.slurm)    # N = 16: the array is 0 ... N-1
#   sbatch --dependency=afterok:$jid launch/merge_shards.slurm          # once every shard has finished
#
# Task K runs `tmnet data prepare RAW --out OUT/shard_K --shard K/N` with one worker per CPU of its
# allocation. A task that is killed or pre-empted resumes where it stopped when resubmitted
# (`sbatch --array=5 launch/prepare_shards.slurm` reruns shard 5 only); shapes that fail are listed in
# OUT/shard_K/report.json and do not fail the task (it fails only when every shape of its shard did).
# Override the variables below with `sbatch --export=ALL,N=32,RAW=... --array=0-31 ...`.
#SBATCH --job-name=tmnet-prepare
#SBATCH --array=0-15
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
#SBATCH --time=24:00:00
#SBATCH --output=tmnet-prepare-%A_%a.log

set -euo pipefail

RAW=${RAW:-/shared/raw/chairs}            # raw shape folders (one sub-folder per shape), seen by every node
OUT=${OUT:-/shared/prepared/chairs}       # the shards go to OUT/shard_0 ... OUT/shard_{N-1}
N=${N:-16}                                # number of shards: keep --array at 0-(N-1)
CATEGORY=${CATEGORY:-chair}
PREPARE_FLAGS=${PREPARE_FLAGS:-"--l 256"} # every other prepare flag: the same for all shards (merge checks)
VENV=${VENV:-$HOME/tmnet-jax/.venv}       # the virtual environment tmnet is installed in

K=${SLURM_ARRAY_TASK_ID:?submit as an array job: sbatch --array=0-$((N - 1)) $0}
# shellcheck disable=SC2086  # PREPARE_FLAGS is a list of flags
exec "$VENV/bin/tmnet" data prepare "$RAW" --category "$CATEGORY" --out "$OUT/shard_$K" --shard "$K/$N" \
    --workers "${SLURM_CPUS_PER_TASK:-1}" --quiet $PREPARE_FLAGS
