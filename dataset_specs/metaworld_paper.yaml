# membot collect metaworld --config_path=dataset_specs/metaworld_paper.yaml
# The MEMBOT paper's setting as written: 60 episodes of 40 steps per task, no success filter.
tasks: [drawer-close-v3, handle-press-v3, plate-slide-v3, push-v3, reach-v3]
protocol: paper
repo_id: local/metaworld_paper
