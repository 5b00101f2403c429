"""Plans: what a run or a grid of runs will do, checked before anything is written."""
