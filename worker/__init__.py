"""trifocal worker: the one place where the job queue meets the numba solver core.

`python -m worker` loads the witness set and every start system and warms the JIT once,
then runs an rq worker that forks a work horse per job: the horse inherits the loaded
data and the compiled kernels, so a job pays for neither.
"""
