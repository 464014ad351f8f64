# Dynamic positioning (dp_lumped, thesis Tab. 9.2) over seeds: how the convergence times and the final pose
# error vary with the measurement noise and the estimator's random initial estimate. ~2 s per run and core.
name: dp_seeds
scenario: dp_lumped
runner: inprocess
seeds: "1-8"
