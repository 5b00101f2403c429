"""Experiment configuration: frozen dataclasses loaded from experiments/*.toml.

A config is named by a path or by the name of a shipped config (`thesis`, `quick`: the
package's `experiments/` folder, qdcli.data). A map's `wad` is a path relative to the
config file that names it, like `base`: the shipped configs say `../maps/<name>.wad`, so
they find the shipped maps, and the copies `qd init DIR` writes find DIR/maps/.

INTERFACE (shared by features, modules, agent, schedules, runner): the class and field
names below are fixed. Below them: `load_config` (TOML -> validated `Config`),
`override` (dotted-key changes, re-validated), `config_to_dict`/`dump_config` (the
resolved config as TOML, for run.toml).

Units: steps are learning steps (one step = `game.frameskip` tics), timeouts are tics
(35 tics = 1 s), distances are map units, angles degrees.
"""

from __future__ import annotations

from qdcli.config.checking import (  # noqa: F401
    MAX_COUNT,
    MAX_SEED,
    MAX_SEEDS,
    RESOLUTIONS,
)
from qdcli.config.experiment_grid import (  # noqa: F401
    EXPERIMENT_METHODS,
    FINETUNE_METHODS,
    is_run_name,
)
from qdcli.config.overrides import (  # noqa: F401
    parse_set,
)
from qdcli.config.reading import (  # noqa: F401
    config_file,
    config_from_dict,
    is_config_name,
    load_config,
    override,
)
from qdcli.config.schema import (  # noqa: F401
    BINARY_BUTTONS,
    BUTTONS,
    DEFAULT_CONFIG,
    GRID_TYPES,
    IGNORE_OPS,
    METHOD_NAMES,
    SHAPING_KEYS,
    AgentConfig,
    Config,
    DistanceGrid,
    EvalConfig,
    ExperimentConfig,
    ExperimentRun,
    GameConfig,
    GridSplit,
    IgnoreRule,
    MapConfig,
    MethodConfig,
    ModuleConfig,
    ObjectGrid,
    Priority,
    RewardConfig,
    Schedule,
    ScoreRule,
)
from qdcli.config.sections import (  # noqa: F401
    parse_score_rule,
)
from qdcli.config.writing import (  # noqa: F401
    config_to_dict,
    dump_config,
)
