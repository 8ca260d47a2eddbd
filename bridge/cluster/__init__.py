"""Running on a cluster: the Slurm launcher of Hydra sweeps and a job's pre-emption (stop at a safe point,
requeue, resume). Imports nothing else of this package: a tracker or a trainer is passed in."""
