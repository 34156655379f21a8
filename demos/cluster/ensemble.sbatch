#!/bin/bash
# Slurm job array for one figure demo's full ensemble (the paper's 20 samples per system and
# field). Each array task runs its share of the members (--task/--tasks) with mpirun, each
# member on RANKS_PER_MEMBER ranks; finished members are skipped, interrupted ones resume
# from their checkpoints, so the array can simply be resubmitted. When all tasks are done,
# run the same demo once with --plot-only to average, plot and check.
#
#   sbatch --array=0-19 demos/cluster/ensemble.sbatch demos/fig03_stress_strain.py
#   # while it runs (any node; reads the run directories only):
#   python demos/fig03_stress_strain.py --full --status
#   # afterwards:
#   python demos/fig03_stress_strain.py --full --plot-only
#
# One rank per member is the default: two serial members at once give 1.89x the throughput
# of one, one member on 2 ranks 1.44x (benchmarks/RESULTS.md, "Two members at once"). Set
# RANKS_PER_MEMBER=2 (or more) only for the last few members of an ensemble or when one
# member (1.65 GiB for the paper's sample) does not fit a core's share of the memory.
#
# Adapt the partition, the time limit and the environment set-up to your cluster.
#SBATCH --job-name=ferrofem-ensemble
#SBATCH --ntasks=4
#SBATCH --cpus-per-task=1
#SBATCH --mem-per-cpu=4G
#SBATCH --time=12:00:00
#SBATCH --output=ferrofem-%A_%a.out

set -euo pipefail
DEMO=${1:?usage: sbatch --array=0-N demos/cluster/ensemble.sbatch demos/figNN_name.py}
RANKS_PER_MEMBER=${RANKS_PER_MEMBER:-1}
OUT=${OUT:-out}
cd "${SLURM_SUBMIT_DIR}"
source .venv/bin/activate   # made by .ci/install.sh (or your own FEniCSx environment)
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
mpirun -n "${SLURM_NTASKS}" python -m mpi4py "${DEMO}" --full \
    --ranks-per-member "${RANKS_PER_MEMBER}" \
    --task "${SLURM_ARRAY_TASK_ID}" --tasks "${SLURM_ARRAY_TASK_COUNT}" \
    --out "${OUT}/$(basename "${DEMO}" .py)" --quiet
