"""The compiled feature encoder is the thesis-era numpy binners (tests/reference_binners.py),
packed, index for index; and `FeatureEncoder` is `kernels.pack(features_of(modules, obs))`.

Checked on the shipped thesis modules and on hand-made ones (ignore rules on every
variable, both ops), on random observations and on the edges where binning is decided:
exact bin edges in float32, max_r, the field of view's edges, NaN, no objects, no rays.
"""

import numpy as np
import pytest
from reference_binners import reference_features
from test_modules import FOV, MODULES
from thesis_names import MODULE_NAMES

from qdcli.agent import kernels
from qdcli.agent.modules import FeatureEncoder, build_modules, features_of
from qdcli.config import load_config
from qdcli.errors import QdError
from qdcli.observation import Kind, Observation, VisibleObjects

THESIS = load_config("thesis")


def observation(rng, *, n_objects, rays, health, armor, shells, edges=()):
    kinds = rng.integers(0, len(Kind), n_objects).astype(np.int8)
    distance = rng.uniform(-10.0, 1200.0, n_objects)
    bearing = rng.uniform(-200.0, 200.0, n_objects)
    for i, (d, b) in enumerate(edges[:n_objects]):  # values exactly on edges
        distance[i], bearing[i] = d, b
    objects = VisibleObjects(kinds, distance.astype(np.float32), bearing.astype(np.float32))
    return Observation(
        step=1, health=health, armor=armor, shells=shells, kills=0, x=0.0, y=0.0,
        angle=0.0, objects=objects, rays=rays,
    )  # fmt: skip


def expected(modules, obs):
    want = kernels.pack([reference_features(m, obs) for m in modules])
    assert kernels.pack(features_of(modules, obs)).tolist() == want.tolist()
    return want


def random_rays(rng, n):
    rays = rng.uniform(-5.0, 1900.0, n).astype(np.float32)
    rays[rng.random(n) < 0.1] = np.float32(np.nan)
    return rays


@pytest.mark.parametrize("bias", [False, True])
def test_thesis_modules_random_observations(bias):
    modules = build_modules(THESIS.modules, MODULE_NAMES, THESIS.game.fov, bias)
    encoder = FeatureEncoder(modules)
    rays_n = THESIS.modules["exploration"].grid.rays
    rng = np.random.default_rng(0)
    for _ in range(3000):
        obs = observation(
            rng,
            n_objects=int(rng.integers(0, 9)),
            rays=random_rays(rng, rays_n) if rng.random() < 0.9 else np.zeros(0, np.float32),
            health=float(rng.choice([0, 25, 99, 100, 101, 200])),
            armor=float(rng.choice([0, 99, 100, 150, 200])),
            shells=int(rng.choice([0, 1, 29, 30, 47, 50])),
        )
        assert encoder.encode(obs).tolist() == expected(modules, obs).tolist()


def test_hand_made_modules_on_every_edge():
    modules = build_modules(MODULES, list(MODULES), FOV, True)
    encoder = FeatureEncoder(modules)
    # max_r 1000 in 4 bins of 250, fov 90 in 3 bins of 30; rays 4 x 4 bins of 100
    on_edges = [(d, b) for d in (0.0, 250.0, 500.0, 1000.0, 1000.01) for b in (-45, -15, 15, 45)]
    ray_edges = np.array([0.0, 100.0, 399.99, 400.0], np.float32)
    rng = np.random.default_rng(1)
    for i in range(2000):
        edges = [on_edges[j] for j in rng.permutation(len(on_edges))]
        obs = observation(
            rng, n_objects=int(rng.integers(1, 7)), edges=edges,
            rays=ray_edges if i % 2 else random_rays(rng, 4),
            health=float(rng.choice([99, 100])), armor=float(rng.choice([99, 100, 200])),
            shells=int(rng.choice([0, 29, 30, 47])),
        )  # fmt: skip
        assert encoder.encode(obs).tolist() == expected(modules, obs).tolist()


def test_nan_objects_and_empty_view():
    modules = build_modules(MODULES, list(MODULES), FOV, False)
    encoder = FeatureEncoder(modules)
    nan = np.float32(np.nan)
    objects = VisibleObjects(
        np.array([Kind.MEDIKIT, Kind.IMP], np.int8), np.array([nan, 10.0], np.float32),
        np.array([0.0, nan], np.float32),
    )  # fmt: skip
    obs = Observation(1, 50.0, 0.0, 20, 0, 0.0, 0.0, 0.0, objects=objects, rays=np.zeros(4, "f4"))
    packed = encoder.encode(obs)
    assert packed.tolist() == expected(modules, obs).tolist()
    assert packed[:4].tolist() == [0, 0, 0, 0]  # the NaN objects are in no cell
    empty = Observation(1, 50.0, 0.0, 20, 0, 0.0, 0.0, 0.0)
    assert encoder.encode(empty).tolist() == [0, 0, 0, 0, 0]


def test_results_alternate_between_two_buffers():
    modules = build_modules(MODULES, list(MODULES), FOV, True)
    encoder = FeatureEncoder(modules)
    obs = Observation(1, 50.0, 0.0, 20, 0, 0.0, 0.0, 0.0, rays=np.zeros(4, "f4"))
    first, second, third = encoder.encode(obs), encoder.encode(obs), encoder.encode(obs)
    assert not np.shares_memory(first, second)
    assert np.shares_memory(first, third)  # valid until the call after next


def test_wrong_ray_count_names_the_module():
    modules = build_modules(MODULES, list(MODULES), FOV, False)
    obs = Observation(1, 50.0, 0.0, 20, 0, 0.0, 0.0, 0.0, rays=np.zeros(3, "f4"))
    with pytest.raises(QdError, match="module exploration: observation has 3 rays"):
        FeatureEncoder(modules).encode(obs)
