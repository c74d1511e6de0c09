"""The policies ``decplm eval plm``, ``sweep`` and ``demo`` run, named as the command line names them, and what a
policy's training decided about the environment it must run in.

A policy is ``scripted`` (the scripted pinch-lift controller), ``reference`` (the zero action on the IK arm
reference), an exported ``.onnx`` actor (one session per robot) or a PLM training checkpoint (``.pt``, its actor run
by Warp kernels). :func:`evaluation_context` reads back from the checkpoint (or the ONNX actor's JSON sidecar) the
low-level policy it was trained on, its contact-frame mode and its arm references, so it is evaluated as it learned.
Importing this module imports neither Warp nor torch (the command line does, at start).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

from decplm.checkpoints import load_checkpoint
from decplm.errors import DecplmError

SHIPPED_POLICIES = Path(__file__).resolve().parents[2] / "assets" / "policies"
"""Where shipped policies live in a source checkout: ``high_level.pt`` (a PLM training checkpoint) or
``high_level.onnx`` (an exported actor), and the low level ``locomotion.pt``."""


def load_policy_checkpoint(path: str | Path) -> dict[str, Any]:
    """A policy's training checkpoint, read; a missing file is an error naming it (and a file that is not a
    checkpoint raises :class:`~decplm.errors.CheckpointMismatchError`, naming it)."""
    path = Path(path)
    if not path.exists():
        raise DecplmError(f"policy {path} does not exist")
    return load_checkpoint(path)


def make_plm_policy(spec: str):
    """The policy ``spec`` names: ``scripted``, ``reference``, an exported ``.onnx`` actor or a training checkpoint."""
    from decplm.sim.evaluation import (
        CentralizedPolicy,
        MLPPolicy,
        ReferencePolicy,
        ScriptedPolicy,
        centralized_team_size,
    )

    if spec == "scripted":
        return ScriptedPolicy()
    if spec == "reference":
        return ReferencePolicy()
    path = Path(spec)
    if path.suffix.lower() == ".onnx":
        from decplm.sim.decentralized import DecentralizedOnnxPolicy

        return DecentralizedOnnxPolicy(path)
    checkpoint = load_policy_checkpoint(path)
    if centralized_team_size(checkpoint) is not None:
        return CentralizedPolicy.from_checkpoint(checkpoint, name=str(path))
    return MLPPolicy.from_checkpoint(checkpoint, name=str(path))


@lru_cache(maxsize=64)
def fixed_team_size(spec: str) -> int | None:
    """The one team size the policy ``spec`` names can act for (a centralized checkpoint's), or None: the scripted
    and reference controllers, exported actors and every per-robot actor run on any team. A spec that is not a
    readable checkpoint file is None here (``make_plm_policy`` names what is wrong with it)."""
    from decplm.sim.evaluation import centralized_team_size

    path = Path(spec)
    if spec in ("scripted", "reference") or path.suffix.lower() == ".onnx" or not path.is_file():
        return None
    return centralized_team_size(load_policy_checkpoint(path))


def demo_team(spec: str | None = None) -> tuple[Any, dict[str, Any], str | None]:
    """``(policy, context, note)``: the team ``decplm demo`` runs, the
    :class:`~decplm.sim.evaluation.EvaluationConfig` fields its training decided (:func:`evaluation_context`),
    and a note to show when it is a stand-in (else None).

    ``spec`` is any team :func:`make_plm_policy` takes; None picks the shipped one: ``high_level.pt``, else
    ``high_level.onnx``, else the IK reference's zero action on the shipped ``locomotion.pt``, else the scripted
    pinch-lift controller.
    """
    from decplm.sim.evaluation import MLPPolicy, ReferencePolicy, ScriptedPolicy

    checkpoint_path, onnx_path = SHIPPED_POLICIES / "high_level.pt", SHIPPED_POLICIES / "high_level.onnx"
    if spec:  # any team `eval plm --policy` takes, e.g. a run's checkpoints/last.pt
        return make_plm_policy(spec), evaluation_context(spec), None
    if checkpoint_path.exists():
        policy = MLPPolicy.from_checkpoint(load_policy_checkpoint(checkpoint_path), name=str(checkpoint_path))
        return policy, evaluation_context(str(checkpoint_path)), None
    if onnx_path.exists():
        from decplm.sim.decentralized import DecentralizedOnnxPolicy

        policy = DecentralizedOnnxPolicy(onnx_path)
        return policy, evaluation_context(str(onnx_path)), None
    if (SHIPPED_POLICIES / "locomotion.pt").exists():
        context = evaluation_context("reference")
        note = (f"decplm: no shipped high-level policy in {SHIPPED_POLICIES} yet; running the IK reference's zero action "
                f"(no network: each robot reaches, squeezes, lifts and holds from its own contact frame) on {context['low_level_policy']}")
        return ReferencePolicy(), context, note
    return ScriptedPolicy(), {}, f"decplm: no shipped policies in {SHIPPED_POLICIES}; running the scripted pinch-lift controller instead"


def policy_training_context(spec: str) -> tuple[str | None, str]:
    """(low-level checkpoint, contact-frame mode) a PLM training checkpoint was trained with; defaults otherwise."""
    context = evaluation_context(spec)
    return context["low_level_policy"], context["contact_frame_mode"]


def contact_frame_settings(plm: dict[str, Any]) -> dict[str, str]:
    """How a PLM checkpoint's policy was shown its contact frame, from the checkpoint's ``plm`` record:
    ``contact_frame_mode`` (``cf_init`` for a ``cf_init`` variant, else ``cf+``) and ``contact_frame_hold`` (its
    ``annealing.contact_frame_hold``, else ``base``: a run from before the field)."""
    return {"contact_frame_mode": "cf_init" if (plm.get("variant") or {}).get("cf_init") else "cf+",
            "contact_frame_hold": (plm.get("annealing") or {}).get("contact_frame_hold", "base")}


def evaluation_context(spec: str, low_level: str | None = None) -> dict[str, Any]:
    """The :class:`~decplm.sim.evaluation.EvaluationConfig` fields a policy's training decides, for ``decplm eval
    plm``, ``decplm demo`` and sweeps: the low-level checkpoint, the contact-frame mode and hold a PLM training
    checkpoint was trained with, and its arm references (``PLMEnvConfig.ARM_REFERENCE_FIELDS``: the lift and squeeze
    references, from the run's env overrides, or from the JSON sidecar ``decplm export`` writes beside an ONNX actor);
    the IK reference for ``reference``; the defaults otherwise (scripted, a run without them, an ONNX file without its
    sidecar). ``low_level`` (a ``--low-level`` file), if given, replaces the low-level checkpoint whatever the policy
    was trained with."""
    if low_level:
        if not Path(low_level).exists():
            raise DecplmError(f"--low-level checkpoint {low_level} does not exist")
        return {**evaluation_context(spec), "low_level_policy": low_level}
    from decplm.sim.plm_env import arm_reference_settings

    context = {"low_level_policy": None, "contact_frame_mode": "cf+", "contact_frame_hold": "base", **arm_reference_settings({})}
    if spec == "reference":  # it walks on the shipped low level (its base holds need one)
        from decplm.sim.evaluation import REFERENCE_SQUEEZE

        shipped = SHIPPED_POLICIES / "locomotion.pt"
        context.update(arm_reference_ik=True, arm_squeeze_reference=REFERENCE_SQUEEZE,
                       low_level_policy=str(shipped) if shipped.exists() else None)
        return context
    path = Path(spec)
    if path.suffix.lower() == ".onnx" and path.with_suffix(".json").exists():
        sidecar = json.loads(path.with_suffix(".json").read_text())
        context.update(arm_reference_settings(sidecar))
        context.update({name: sidecar[name] for name in ("contact_frame_mode", "contact_frame_hold") if name in sidecar})
    if spec == "scripted" or path.suffix.lower() != ".pt" or not path.exists():
        return context
    checkpoint = load_checkpoint(path)
    plm = checkpoint.get("plm") or {}
    context.update(contact_frame_settings(plm))
    context.update(arm_reference_settings(plm.get("env") or {}))
    if isinstance(checkpoint.get("low_level"), dict):
        context["low_level_policy"] = str(path)  # the low level it trained on travels inside it (low_level_bundle)
    else:
        context["low_level_policy"] = find_low_level(plm.get("low_level_policy"), path)
    return context


def find_low_level(recorded: str | None, checkpoint: Path) -> str | None:
    """The low-level checkpoint a PLM run recorded, found on this machine.

    Runs record the absolute path they loaded, which names another machine's checkout when a policy trained on
    the GPU machine is shipped. When it is gone, a file at the same place under ``assets/policies/`` of this
    checkout (or beside the high-level checkpoint) stands in for it, and a note says so; None if neither exists."""
    if not recorded:
        return None
    if Path(recorded).exists():
        return recorded
    parts = Path(recorded).parts
    tail = Path(*parts[parts.index("assets"):]) if "assets" in parts else Path(Path(recorded).name)
    for candidate in (SHIPPED_POLICIES.parent.parent / tail, checkpoint.parent / Path(recorded).name):
        if candidate.exists():
            print(f"decplm: low-level policy {recorded} (recorded in {checkpoint.name}) is not on this machine; using {candidate}")
            return str(candidate)
    print(f"decplm: low-level policy {recorded} (recorded in {checkpoint.name}) is not on this machine; bases hold their stance")
    return None

