"""Not code: this folder is installed as the package data `qdcli.data.maps` (see
pyproject.toml and qdcli/data/__init__.py): the map sources and their built WADs."""
