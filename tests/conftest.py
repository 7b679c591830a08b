"""Shared fixtures: models are compiled once per session (the cache makes reruns fast)."""
import pytest

from slipgen.codegen import compile_model
from slipgen.model import available_models, load_model

MODEL_NAMES = sorted(available_models())


@pytest.fixture(scope="session")
def compiled():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = compile_model(load_model(name))
        return cache[name]

    return get


def random_state(model, rng, p):
    """A plausible random state: lengths near rest, angles and velocities moderate."""
    names = model.state_names
    x = rng.uniform(-0.5, 0.5, model.nx)
    pd = dict(zip(model.param_names, p))
    for i, n in enumerate(names[: model.nq]):
        if n.startswith("l"):
            x[i] = pd.get("l_0", 1.0) * rng.uniform(0.7, 1.1)
        if n == "y":
            x[i] = rng.uniform(0.8, 1.5) * pd.get("l_0", 1.0)
        if n in ("q1", "q2"):
            x[i] = rng.uniform(-1.0, 1.0)
    return x
