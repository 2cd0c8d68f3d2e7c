# membot collect metaworld --config_path=dataset_specs/metaworld_standard.yaml
# The five MetaWorld tasks under the standard protocol (docs/protocol.md): 60 expert episodes per task,
# each run to its first success (at most 150 steps), positions from metaworld.MT1(task, seed=0).
tasks: [drawer-close-v3, handle-press-v3, plate-slide-v3, push-v3, reach-v3]
protocol: standard
repo_id: local/metaworld_standard
