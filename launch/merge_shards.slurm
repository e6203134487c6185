#!/bin/bash
# Merge the shards of launch/prepare_shards.slurm into one data set, once they have all finished:
#
#   sbatch --dependency=afterok:$jid launch/merge_shards.slurm     # jid: the array job's id
#
# Runs `tmnet data merge OUT/shard_* --out DATASET`: refused (exit status 2, nothing written) when a shard
# is missing, was prepared with other settings or has a damaged file; rerun that shard's prepare task and
# submit this again. Shape files are hard-linked when DATASET is on the shards' file system (then the shards
# can be deleted without freeing their space), copied otherwise. DATASET must not exist yet (or be empty);
# add --force to MERGE_FLAGS to replace a data set merged earlier.
#SBATCH --job-name=tmnet-merge
#SBATCH --cpus-per-task=1
#SBATCH --mem=4G
#SBATCH --time=4:00:00
#SBATCH --output=tmnet-merge-%j.log

set -euo pipefail

OUT=${OUT:-/shared/prepared/chairs}       # where prepare_shards.slurm wrote OUT/shard_K
DATASET=${DATASET:-$OUT/dataset}          # the merged data set
MERGE_FLAGS=${MERGE_FLAGS:-}              # e.g. --force
VENV=${VENV:-$HOME/tmnet-jax/.venv}

shopt -s nullglob
shards=("$OUT"/shard_*)
if [ ${#shards[@]} -eq 0 ]; then
    echo "merge_shards.slurm: no $OUT/shard_* folder (run launch/prepare_shards.slurm first)" >&2
    exit 2
fi
# shellcheck disable=SC2086  # MERGE_FLAGS is a list of flags
exec "$VENV/bin/tmnet" data merge "${shards[@]}" --out "$DATASET" --quiet $MERGE_FLAGS
