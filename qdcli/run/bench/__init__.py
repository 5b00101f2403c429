"""`qd bench` and the training speed behind every time estimate."""
