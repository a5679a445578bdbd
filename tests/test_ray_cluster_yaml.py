"""ray_cluster.yaml, validated offline against the cluster-launcher schema of the installed Ray."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import ray
import yaml

CLUSTER_YAML = Path(__file__).resolve().parents[1] / "ray_cluster.yaml"
SCHEMA = Path(ray.__file__).parent / "autoscaler" / "ray-schema.json"


@pytest.fixture(scope="module")
def cluster() -> dict[str, Any]:
    data = yaml.safe_load(CLUSTER_YAML.read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data


@pytest.fixture(scope="module")
def validator() -> Any:
    schema = json.loads(SCHEMA.read_text(encoding="utf-8"))
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def errors(validator: Any, config: dict[str, Any]) -> list[str]:
    return [
        f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(config)
    ]


def test_the_config_matches_the_schema(validator: Any, cluster: dict[str, Any]) -> None:
    assert errors(validator, cluster) == []


def test_the_schema_catches_a_misspelt_key(validator: Any, cluster: dict[str, Any]) -> None:
    # Otherwise the test above would pass against a schema that accepts anything.
    bad = copy.deepcopy(cluster)
    bad["max_worker"] = bad.pop("max_workers")
    assert errors(validator, bad)
    bad = copy.deepcopy(cluster)
    bad["available_node_types"]["rollout_cpu"]["resources"] = "16 CPUs"
    assert errors(validator, bad)


def node_types(cluster: dict[str, Any]) -> dict[str, dict[str, Any]]:
    types: dict[str, dict[str, Any]] = cluster["available_node_types"]
    return types


def test_the_head_is_a_cpu_node(cluster: dict[str, Any]) -> None:
    head = node_types(cluster)[cluster["head_node_type"]]
    assert head["resources"].get("GPU", 0) == 0
    assert "CPU" in head["resources"]


def test_there_is_a_cpu_rollout_node_type(cluster: dict[str, Any]) -> None:
    rollout = [
        t
        for t in node_types(cluster).values()
        if "rollout" in t["resources"] and t["resources"].get("GPU", 0) == 0
    ]
    assert len(rollout) == 1
    assert rollout[0]["resources"]["CPU"] >= 1
    assert rollout[0]["max_workers"] >= 1


def test_there_is_a_gpu_learner_node_type(cluster: dict[str, Any]) -> None:
    learners = [t for t in node_types(cluster).values() if "learner" in t["resources"]]
    assert len(learners) == 1
    assert learners[0]["resources"].get("GPU", 0) >= 1
    assert learners[0]["max_workers"] >= 1


def test_the_workers_fit_under_max_workers(cluster: dict[str, Any]) -> None:
    workers = [
        t.get("max_workers", 0)
        for name, t in node_types(cluster).items()
        if name != cluster["head_node_type"]
    ]
    assert all(n <= cluster["max_workers"] for n in workers)


def test_setup_installs_the_project(cluster: dict[str, Any]) -> None:
    commands = [
        *cluster.get("setup_commands", []),
        *cluster.get("head_setup_commands", []),
        *cluster.get("worker_setup_commands", []),
    ]
    assert any("make" in c.split() or "pip install" in c for c in commands), commands
    # the make target named there is the Makefile's install stamp
    makefile = (CLUSTER_YAML.parent / "Makefile").read_text(encoding="utf-8")
    assert "STAMP := $(VENV)/.installed" in makefile
    assert any(".venv/.installed" in c for c in commands)
