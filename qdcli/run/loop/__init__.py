"""One seed's loop: its tasks, training phases, episodes, the compiled step, evaluation."""
