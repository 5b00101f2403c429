"""The learner: binary features, the modules, the agent and its arbitrators, weights."""
