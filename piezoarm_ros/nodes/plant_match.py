"""``piezoarm replay --lockstep-with``: the fresh plant must be of the bag's configuration.

The bag carries the configuration it was recorded with (:mod:`piezoarm_ros.core.provenance`,
written by the recorder); each publisher of the trigger topic that has a ``config`` parameter
(a piezoarm plant) is asked for it over its parameter service, and a plant of another
configuration or ``dt`` is refused with one line before anything is replayed: the recorded
voltages answer the recorded states, not another model's.
"""
from __future__ import annotations

from typing import Any

from ..core.config import load_config
from ..core.provenance import config_mismatch, recorded_config
from ..errors import ConfigError

ASK_TIMEOUT_S = 5.0


def _plant_config_path(node: Any, executor: Any, fq_name: str, timeout_s: float) -> str | None:
    """The ``config`` parameter of node ``fq_name``, or None if it has none (not a plant)."""
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, fq_name)
    try:
        if not client.wait_for_services(timeout_sec=timeout_s):
            return None
        future = client.get_parameters(["config"])
        executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        result = future.result()
        if result is None or not result.values:
            return None
        return result.values[0].string_value or None
    finally:
        for name, value in list(vars(client).items()):
            if name.endswith("_client"):
                node.destroy_client(value)


def check_plants(node: Any, executor: Any, publishers: list[Any], custom_data: dict[str, str], bag: str,
                 timeout_s: float = ASK_TIMEOUT_S) -> None:
    """:class:`ConfigError` if a plant among ``publishers`` (topic endpoint infos) runs another
    configuration or ``dt`` than the one recorded in the bag (nothing to check without one)."""
    recorded = recorded_config(custom_data, bag)
    if recorded is None:
        return
    for fq in sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in publishers}):
        path = _plant_config_path(node, executor, fq, timeout_s)
        if path is None:
            continue
        mismatch = config_mismatch(recorded, load_config(path))
        if mismatch is not None:
            raise ConfigError(f"--lockstep-with: {bag} was recorded with another model than {fq} runs ({path}): "
                              f"{mismatch} (allowed: a plant of the recorded configuration)")
