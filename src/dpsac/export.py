"""`dpsac export`: a run's deterministic policy as one self-contained file, ONNX or safetensors.

The exported policy is the one ``load_policy`` runs (SPEC A4): for DP-SAC every member's mean action
tanh(mean_k), chosen by the run's selection rule evaluated at those actions, or one member alone; for SAC the
mean action; for TD3 the actor's tanh(mu(s)). Actions come out in the task's units. Beside the file, a JSON
describes the observation and action spaces, the rescaling from [-1, 1], and the computation.

The ONNX graph is built node by node with ``onnx.helper`` (no PyTorch): MatMul/Add/Relu per layer, the
squashed-Gaussian log-density at the mean action, ArgMin/ArgMax over members and GatherElements for the
selection, then the affine rescaling. numpy and JAX remain free of it: ``onnx`` is imported here only.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

import numpy as np

from dpsac import selection
from dpsac.config import ConfigError
from dpsac.policy import FORMAT, FORMAT_VERSION, Policy, load_policy, write_policy

if TYPE_CHECKING:
    import onnx

ExportFormat = Literal["onnx", "safetensors"]
FORMATS: tuple[str, ...] = get_args(ExportFormat)
# Opset 17 with IR version 8: every onnxruntime since 1.13 and most other runtimes load it.
OPSET, IR_VERSION = 17, 8
ONNX_FORMAT = FORMAT + "-onnx"


def describe(policy: Policy) -> dict[str, Any]:
    """What a user of the exported file needs beyond the weights: spaces, rescaling and the computation."""
    meta = policy.meta
    low, high = policy.act_low, policy.act_high
    if meta["kind"] == "deterministic":
        head = "a = tanh(h) with h the network's output"
    else:
        rule = "arg" + selection.extremum(meta["select"])
        head = (
            "h splits into (mean, log_std); log_std is clipped to log_std_bounds; each member's action is "
            "a_k = tanh(mean_k)"
            + (
                f"; the selected member is {rule}_k log pi_k(a_k|s) (a tie to the lowest k), log pi_k(tanh(mean_k)) = "
                "sum over action dims of (-log(2 pi)/2 - log_std_k - 2 (log 2 - mean_k - softplus(-2 mean_k)))"
                if policy.n_members > 1
                else ""
            )
        )
    return {
        "observation": {"shape": [meta["obs_dim"]], "dtype": "float32"},
        "action": {"shape": [meta["act_dim"]], "dtype": "float32", "low": low.tolist(), "high": high.tolist()},
        "rescaling": {
            "from": [-1.0, 1.0],
            "formula": "action = low + (a + 1) / 2 * (high - low)",
            "scale": (0.5 * (high - low)).tolist(),
            "offset": (low + 0.5 * (high - low)).tolist(),
        },
        "forward": (
            f"{meta['n_members']} member(s) of an MLP with ReLU between layers, "
            "layers.{i}.w [members, in, out] and layers.{i}.b [members, out]: h = relu(x w + b), none after the last; "
            + head
        ),
    }


def deterministic(policy: Policy, member: int | None) -> Policy:
    """The policy to export: one member if asked (or if the run evaluates a fixed member), else all of them."""
    if member is not None:
        return policy.member(member)
    fixed = policy.meta.get("eval_policy", "select")
    if fixed != "select" and policy.n_members > 1:
        return policy.member(int(fixed))
    return policy


def onnx_model(policy: Policy) -> onnx.ModelProto:
    """The policy as an ONNX graph: ``obs`` [batch, obs_dim] -> ``action`` [batch, act_dim] in task units
    (and ``member`` [batch], the selected member counted from 0, when there is a selection)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    meta = policy.meta
    act_dim, k = int(meta["act_dim"]), policy.n_members
    nodes: list[onnx.NodeProto] = []
    inits: list[onnx.TensorProto] = []

    def const(name: str, value: Any, dtype: Any = np.float32) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def node(op: str, inputs: list[str], output: str, **attrs: Any) -> str:
        nodes.append(helper.make_node(op, inputs, [output], name=output, **attrs))
        return output

    h = "obs"
    for i, (w, b) in enumerate(policy.layers):
        # [batch, in] @ [K, in, out] broadcasts as numpy.matmul does: [K, batch, out], every member at once
        h = node("MatMul", [h, const(f"layers.{i}.w", w)], f"layer{i}.matmul")
        h = node("Add", [h, const(f"layers.{i}.b", b[:, None, :])], f"layer{i}.add")
        if i < len(policy.layers) - 1:
            h = node("Relu", [h], f"layer{i}.relu")

    outputs = [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", act_dim])]
    axis0 = const("axis0", [0], np.int64)
    if meta["kind"] == "deterministic":
        a_k = node("Tanh", [h], "tanh")  # [1, batch, A]
        a = node("Squeeze", [a_k, axis0], "a")
    else:
        halves = const("split", [act_dim, act_dim], np.int64)
        nodes.append(helper.make_node("Split", [h, halves], ["mean", "log_std_raw"], name="split", axis=-1))
        a_k = node("Tanh", ["mean"], "a_k")  # [K, batch, A]
        if k == 1:
            a = node("Squeeze", [a_k, axis0], "a")
        else:
            lo, hi = meta["log_std_bounds"]
            log_std = node("Clip", ["log_std_raw", const("log_std_min", lo), const("log_std_max", hi)], "log_std")
            # log pi(tanh(mean)) as nets.squashed_logp computes it at u = mean (SPEC A4)
            sp = node("Softplus", [node("Mul", ["mean", const("minus2", -2.0)], "minus2_mean")], "softplus")
            inner = node("Sub", [node("Sub", [const("log2", math.log(2.0)), "mean"], "log2_minus_mean"), sp], "inner")
            log_det = node("Mul", [inner, const("two", 2.0)], "log_det")
            gauss = node("Sub", [const("minus_half_log_2pi", -0.5 * math.log(2.0 * math.pi)), log_std], "gauss")
            per_dim = node("Sub", [gauss, log_det], "logp_per_dim")
            logp = node("ReduceSum", [per_dim, const("last_axis", [-1], np.int64)], "logp", keepdims=0)  # [K, B]
            # selection.select as one node: argmin_k s log pi_k is ArgMin of log pi for s = 1, ArgMax for s = -1
            pick = "Arg" + selection.extremum(meta["select"]).capitalize()
            m = node(pick, [logp], "m", axis=0, keepdims=1)  # [1, batch]; select_last_index=0: a tie to the first
            index = node(
                "Expand",
                [
                    node("Unsqueeze", [m, const("axis2", [2], np.int64)], "m3"),
                    const("index_shape", [1, 1, act_dim], np.int64),
                ],
                "index",
            )  # [1, batch, A]
            a = node("Squeeze", [node("GatherElements", [a_k, index], "a_m", axis=0), axis0], "a")
            node("Squeeze", [m, axis0], "member")
            outputs.append(helper.make_tensor_value_info("member", TensorProto.INT64, ["batch"]))
    scale = 0.5 * (policy.act_high - policy.act_low)
    node("Add", [node("Mul", [a, const("scale", scale)], "scaled"), const("offset", policy.act_low + scale)], "action")

    graph = helper.make_graph(
        nodes,
        "dpsac_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", int(meta["obs_dim"])])],
        outputs,
        initializer=inits,
    )
    model = helper.make_model(
        graph, producer_name="dpsac", opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION
    )
    model.doc_string = f"dpsac deterministic policy: {meta['algo']} on {meta['env']}, step {meta.get('step')}"
    onnx.checker.check_model(model)
    return model


def export(source: str | Path, fmt: str, out: str | Path, member: int | None = None) -> tuple[Path, Path]:
    """Write the policy of ``source`` (a run directory or a policy file) to ``out`` and its JSON beside it.

    What ``dpsac export`` does. The JSON (``out`` with the suffix ``.json``) describes the observation and
    action spaces, the rescaling from [-1, 1] to the task's bounds, and the computation. The ONNX graph
    (opset 17) maps ``obs`` [batch, obs_dim] to ``action`` [batch, act_dim] in the task's units, and for
    DP-SAC also gives ``member``, the selected policy (from 0). The safetensors file is the same pair of file
    and JSON as a run's ``policy.safetensors``, which ``load_policy`` reads.

    Args:
        source: a run directory, or a policy file that ``load_policy`` reads.
        fmt: ``"onnx"`` or ``"safetensors"``.
        out: the file to write; its name must end in ``.onnx`` or ``.safetensors``, as ``fmt`` says, and its
            directory must exist.
        member: DP-SAC: export policy ``member`` alone (counted from 1); by default every member and the
            selection rule, or the run's ``--eval-policy`` member.

    Returns:
        (file, JSON): the paths written.

    Raises:
        ConfigError: a bad format, name or directory, an unreadable policy, ONNX export without the
            ``onnx`` package (``pip install 'dpsac[onnx]'``), or an ``out`` that cannot be written (a read-only
            directory, a directory of that name, a disk that fills on the way).
    """
    from dpsac.runs.files import atomic_write_bytes, atomic_write_json, check_output_file

    if fmt not in FORMATS:
        raise ConfigError(f"format={fmt!r} is invalid: must be one of {', '.join(FORMATS)}")
    out = Path(out)
    if out.suffix != f".{fmt}":
        raise ConfigError(f"out={str(out)!r} is invalid: a {fmt} export's name must end in .{fmt}")
    check_output_file(out, "out")
    check_output_file(out.with_suffix(".json"), "out")  # written beside it
    policy = deterministic(load_policy(source), member)
    meta = {k: v for k, v in policy.meta.items() if k not in ("format", "format_version")}
    description = describe(policy)
    stem, json_path = out.with_suffix(""), out.with_suffix(".json")
    if fmt == "safetensors":
        # the same file pair as a run's policy.*: load_policy reads it back
        with _written(out):
            write_policy(stem, [{"w": w, "b": b} for w, b in policy.layers], {**meta, **description})
        return out, json_path
    try:
        model = onnx_model(policy)
    except ImportError as e:
        raise ConfigError(f"ONNX export needs the onnx package ({e}): pip install 'dpsac[onnx]'") from e
    onnx_io = {
        "file": out.name,
        "opset": OPSET,
        "inputs": {"obs": ["batch", meta["obs_dim"]]},
        "outputs": {"action": ["batch", meta["act_dim"]], **({"member": ["batch"]} if policy.n_members > 1 else {})},
    }
    with _written(out):
        atomic_write_bytes(out, model.SerializeToString())
        # its own format name: the JSON describes an .onnx file, not a pair that load_policy reads
        atomic_write_json(
            json_path, {"format": ONNX_FORMAT, "format_version": FORMAT_VERSION, **meta, **description, "onnx": onnx_io}
        )
    return out, json_path


@contextlib.contextmanager
def _written(out: Path) -> Iterator[None]:
    """A write of the export that fails (a disk that fills on the way) as one line, ConfigError, as an output
    refused before any work is; no temporary file is left."""
    from safetensors import SafetensorError

    from dpsac.runs.files import WriteError, write_error

    try:
        yield
    except (OSError, SafetensorError) as e:  # safetensors reports a failed write as its own error
        with contextlib.suppress(OSError):
            out.with_name(f".{out.name}.tmp").unlink(missing_ok=True)  # policy.write_policy's
        raise ConfigError(str(e if isinstance(e, WriteError) else write_error(out, e))) from e
