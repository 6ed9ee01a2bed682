"""Shared fixtures: the default body and task, a per-session map cache, a fresh
results database on SQLite and on PostgreSQL, and a runner of tiny study files."""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from sqlalchemy import create_engine, make_url
from typer.testing import CliRunner

from callosum.plugins.tasks.posture_to_posture import PostureToPosture, PostureToPostureConfig
from callosum.plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig


@pytest.fixture(scope="session", autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep caches out of the working tree; one map build serves the whole session. No
    reference bundle: tests see their own databases only (tests/test_reference_bundle.py
    points $CALLOSUM_REFERENCE at bundles of its own)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("CALLOSUM_CACHE", str(tmp_path_factory.mktemp("cache")))
    mp.setenv("CALLOSUM_REFERENCE", "none")
    yield
    mp.undo()


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module's tests, as the runner's workers train (and steady
    on a busy machine); ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def body() -> TwoArmPlanar:
    return TwoArmPlanar(TwoArmPlanarConfig())


@pytest.fixture(scope="session")
def task(body) -> PostureToPosture:
    return PostureToPosture(PostureToPostureConfig(), body)


@pytest.fixture(scope="session")
def hard_problems(body, task) -> dict[str, np.ndarray]:
    return task.sample(body, 300, np.random.default_rng(123))


PG_URL = os.environ.get("CALLOSUM_TEST_PG_URL")


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path) -> Iterator[str]:
    """A fresh, empty results database on each backend: a SQLite file, and a database of
    its own on the PostgreSQL server at ``$CALLOSUM_TEST_PG_URL`` (``.ci/run`` starts one)."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'results.db'}"
        return
    if not PG_URL:
        pytest.skip("PostgreSQL: CALLOSUM_TEST_PG_URL is not set (.ci/run starts a server)")
    name = f"callosum_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.exec_driver_sql(f'CREATE DATABASE "{name}"')
    yield make_url(PG_URL).set(database=name).render_as_string(hide_password=False)
    with admin.connect() as conn:
        conn.exec_driver_sql(f'DROP DATABASE "{name}" WITH (FORCE)')
    admin.dispose()


@pytest.fixture(scope="session")
def run_study(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str, str], str]:
    """``run_study(name, text)``: write the study file ``name.toml`` to a fresh folder,
    ``callosum run`` it there (its database and artifacts beside it) and return the
    database URL; a failed run fails the test with the CLI's output."""
    from callosum.framework.cli import app

    def run(name: str, text: str) -> str:
        root = tmp_path_factory.mktemp(name)
        (root / f"{name}.toml").write_text(text)
        url = f"sqlite:///{root / 'results.db'}"
        args = ["run", str(root / f"{name}.toml"), "--db", url, "--artifacts", str(root / "runs")]
        done = CliRunner().invoke(app, args)
        assert done.exit_code == 0, done.output
        return url

    return run
