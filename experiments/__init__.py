"""Not code: this folder is installed as the package data `qdcli.data.experiments`
(see pyproject.toml and qdcli/data/__init__.py), so `--config thesis` works anywhere."""
