"""The game world: the ViZDoom engine, the game session, and the maps built from source."""
