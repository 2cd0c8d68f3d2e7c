"""Online finetuning of pretrained MEMBOT policies (recurrent SAC)."""
