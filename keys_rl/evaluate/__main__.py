from keys_rl.evaluate.run import hydra_entry

hydra_entry()
