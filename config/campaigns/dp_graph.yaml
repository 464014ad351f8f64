# dp_lumped over 4 seeds through the node graph (msv-launch's processes, DDS, recorder): one bag per run in
# <out>/bags, each run on its own leased ROS_DOMAIN_ID (docs/CAMPAIGNS.md, Runners). The in-process dp_seeds
# campaign gives the same trajectories much faster (docs/BENCHMARKS.md, section campaign); this one keeps every
# run's bag.
name: dp_graph
scenario: dp_lumped
runner: graph
seeds: "1-4"
kpis: [final_position_error, position_convergence_time, heading_convergence_time, nees_pose_mean, nis_mean]
