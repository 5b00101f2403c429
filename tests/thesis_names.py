"""The thesis's modules and maps, as the shipped config names them (modules and maps are
open sets in qd: these are the ones tests of the thesis's experiments expect)."""

from qdcli.config import load_config

_THESIS = load_config("thesis")
MODULE_NAMES = _THESIS.module_names  # ammo, health, armor, shooting, exploration
MAP_NAMES = _THESIS.map_names
