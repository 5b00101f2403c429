"""The learner: binary features, the five modules, the Q-decomposition agent, weights."""
