from keys_rl.train.loop import hydra_entry

hydra_entry()
