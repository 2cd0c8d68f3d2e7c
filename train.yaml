# lerobot-train --config_path=train.yaml
# Pretrain MEMBOT-LSTM (full history) on the local multi-task MetaWorld dataset with the paper's settings:
# 10,000 steps, batch 256, Adam lr 1e-4, lambda = 1.0. Make the dataset first:
#   membot collect metaworld --config_path=dataset_specs/metaworld_standard.yaml
# Any key can be overridden on the command line, e.g. --steps=200 --policy.observer=ssm.
dataset:
  repo_id: local/metaworld_standard   # read from $HF_LEROBOT_HOME/local/metaworld_standard; set root: to move it
  video_backend: pyav                 # state-only data: no video decoder needed
policy:
  type: membot
  observer: lstm
  history: full
  full_history_steps: 150             # standard protocol: demos are at most 150 steps
  recon_weight: 1.0
  optimizer_lr: 1.0e-4
  # device: left out, LeRobot picks CUDA when present (else the CPU); --policy.device=cpu forces the CPU
  push_to_hub: false
steps: 10000
batch_size: 256
num_workers: 2
seed: 1000
log_freq: 100
save_freq: 2500
output_dir: outputs/train/membot_lstm_full
wandb:
  enable: false
