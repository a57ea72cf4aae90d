"""The library's interfaces are ``typing.Protocol``s checked with ``isinstance``, not ``hasattr`` probes: each
Protocol names what a caller may rely on, and the classes that implement it satisfy it."""

from __future__ import annotations

import ast
import typing
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
LIBRARY_DIRS = ("bench", "refiner", "metrics", "data_manifests")
# hasattr on a module is a feature probe of a platform or a library version, not an interface
MODULE_PROBES = {"os", "np"}


def test_library_probes_interfaces_with_protocols_not_hasattr():
    probes = []
    for d in LIBRARY_DIRS:
        for path in sorted((REPO / d).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "hasattr":
                    target = node.args[0]
                    if not (isinstance(target, ast.Name) and target.id in MODULE_PROBES):
                        probes.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not probes, f"hasattr probes of an interface (use a typing.Protocol): {probes}"


def test_accept_decision_names_every_acceptance_column():
    from bench.pipeline import ObjectResult
    from bench.runner.worker import ACCEPT_COLUMNS, AcceptDecision

    assert tuple(typing.get_type_hints(AcceptDecision)) == ACCEPT_COLUMNS
    result = ObjectResult(1, None, None, 0, "miss")
    assert isinstance(result, AcceptDecision)

    class Bare:  # a plugin pipeline's result without the check's fields
        class_id, T_init, T_refined, iterations, status, error = 1, None, None, 0, "ok", ""

    assert not isinstance(Bare(), AcceptDecision)


def test_abstractions_know_their_training_domains():
    from bench.abstractions import NoAbstraction
    from bench.runner.run import KnowsTrainingDomains

    assert isinstance(NoAbstraction(), KnowsTrainingDomains)
    assert not isinstance(object(), KnowsTrainingDomains)


def test_meshes_and_analytic_shapes_meet_the_refiner_protocols():
    from refiner.mesh import Mesh
    from refiner.optim import HasRadius, object_radius
    from refiner.refine import HasFaces, HasVertices

    v = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.2, 0]], np.float32)
    mesh = Mesh("tri", v, np.array([[0, 1, 2]], np.int32))
    assert isinstance(mesh, HasVertices) and isinstance(mesh, HasFaces)
    assert object_radius(mesh) == np.float32(0.2)

    class Ball:
        radius = 0.05

    assert isinstance(Ball(), HasRadius) and not isinstance(Ball(), HasVertices)
    assert object_radius(Ball()) == 0.05
