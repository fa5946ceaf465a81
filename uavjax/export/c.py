"""A dependency-free C99 export of a policy's actor: :func:`export_c` writes ``uavjax_policy.h`` and
``uavjax_policy.c`` (docs/deploy.md, "C (microcontrollers)").

The C step repeats :meth:`uavjax.policy.Policy.act` operation for operation: the window of the last
``k`` observations is the state (``k`` copies of the first at reset, the newest pushed in before
each action, as :func:`uavjax.trainer.window_policy`), every frame becomes actor input as
:func:`uavjax.networks.input_features` makes it, an LSTM actor runs its LSTM over the whole window
from ``h = c = 0`` at every step (:func:`uavjax.networks.lstm_last_hidden`), and the head's output
is squashed to ``bound·tanh(·)``. The weights are ``const float`` arrays (flash on a
microcontroller); nothing is allocated; only ``expf`` and ``tanhf`` come from libm.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

HEADER = "uavjax_policy.h"
SOURCE = "uavjax_policy.c"
PREFIX = "uavjax_policy"
MACRO = "UAVJAX_POLICY"

_VALUES_PER_LINE = 8


@dataclasses.dataclass(frozen=True)
class _Dense:
    """One ``nn.Dense``: ``y = x @ kernel + bias``, ``kernel [in, out]`` as flax stores it."""

    kernel: np.ndarray
    bias: np.ndarray


@dataclasses.dataclass(frozen=True)
class _LSTM:
    """The fused LSTM parameters of :class:`uavjax.networks._LSTMCellParams` (gates i, f, g, o)."""

    w_x: np.ndarray  # [d, 4H]
    w_h: np.ndarray  # [H, 4H]
    b: np.ndarray  # [4H]

    @property
    def size(self) -> int:
        return self.w_h.shape[0]


@dataclasses.dataclass(frozen=True)
class _Actor:
    """Everything of the actor the C code needs, as float32 numpy arrays and plain numbers."""

    window: int
    observation_size: int
    action_size: int
    action_bound: float
    dt: float
    input_scale: tuple[float, ...] | None  # None: the paper's frame features
    feature_scale: np.ndarray  # what each input feature is divided by
    head: tuple[_Dense, ...]  # ReLU between layers, none after the last
    lstm: _LSTM | None
    velocity_feedback: np.ndarray | None  # [3, 3]

    @property
    def feature_size(self) -> int:
        return len(self.feature_scale)


def _f32(x) -> np.ndarray:
    return np.asarray(x, np.float32)


def _dense_layers(tree: dict) -> tuple[_Dense, ...]:
    """The ``Dense_0``, ``Dense_1``, … of an :class:`uavjax.networks.MLP`, in order."""
    names = sorted((k for k in tree if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    return tuple(_Dense(_f32(tree[k]["kernel"]), _f32(tree[k]["bias"])) for k in names)


def _lstm(cell: dict) -> _LSTM:
    """Fuse the cell's per-gate kernels as :class:`uavjax.networks._LSTMCellParams` does."""
    gates = "ifgo"
    return _LSTM(w_x=np.concatenate([_f32(cell[f"i{g}"]["kernel"]) for g in gates], -1),
                 w_h=np.concatenate([_f32(cell[f"h{g}"]["kernel"]) for g in gates], -1),
                 b=np.concatenate([_f32(cell[f"h{g}"]["bias"]) for g in gates], -1))


def _actor(policy) -> _Actor:
    """Read the actor's structure from ``policy.agent.actor`` and its numbers from ``policy.params``."""
    from uavjax.networks import FRAME_FEATURE_SCALE, LSTMActor, MLPActor

    module = policy.agent.actor
    params = policy.params["params"]
    if isinstance(module, LSTMActor):
        lstm, head = _lstm(params["rnn"]["cell"]), _dense_layers(params["head"])
    elif isinstance(module, MLPActor):
        lstm, head = None, _dense_layers(params["MLP_0"])
    else:
        raise TypeError(f"export_c: no C export for the actor {type(module).__name__}")
    feedback = params.get("velocity_feedback")
    scale = FRAME_FEATURE_SCALE if module.input_scale is None else module.input_scale
    return _Actor(window=policy.window, observation_size=policy.actor_observation_size,
                  action_size=module.action_size, action_bound=float(module.action_bound),
                  dt=float(module.dt), input_scale=module.input_scale, feature_scale=_f32(scale),
                  head=head, lstm=lstm,
                  velocity_feedback=None if feedback is None else _f32(feedback["kernel"]))


# -- what the header records ------------------------------------------------------------------------


def params_sha256(policy) -> str:
    """The ``params_sha256`` of the policy's ``policy.json``; for a policy not loaded from disk, the
    digest :func:`uavjax.policy.save_policy` would store."""
    if policy.params_sha256 is not None:
        return policy.params_sha256
    import jax
    from flax import serialization

    from uavjax.io import bytes_digest

    return bytes_digest(serialization.to_bytes(jax.tree.map(np.asarray, policy.params)))


def operation_counts(policy) -> dict[str, int]:
    """What one ``uavjax_policy_act`` computes: multiply-accumulates (dense, LSTM input and recurrent
    terms; the recurrent one is skipped at the window's first frame, where ``h = 0``), ``expf`` calls
    (the LSTM's three sigmoid gates), ``tanhf`` calls (the LSTM's cell gate and output, the squashing)
    and ``flops`` (2 per multiply-accumulate; the element-wise work is left out)."""
    actor = _actor(policy)
    macs = sum(layer.kernel.size for layer in actor.head)
    expf = tanhf = 0
    if actor.lstm is not None:
        k, h = actor.window, actor.lstm.size
        macs += k * actor.lstm.w_x.size + (k - 1) * actor.lstm.w_h.size
        expf, tanhf = 3 * h * k, 2 * h * k
    if actor.velocity_feedback is not None:
        macs += actor.velocity_feedback.size
    tanhf += actor.action_size
    return {"macs": macs, "flops": 2 * macs, "expf": expf, "tanhf": tanhf}


def observation_names(policy) -> list[str]:
    """One name per actor observation element, ``group[i]``; a preview as ``preview_<steps>[i]``."""
    from uavjax.export.common import observation_layout

    names: list[str] = []
    steps = getattr(policy.env_config, "preview_steps", ())
    for group, (start, stop) in observation_layout(policy).items():
        if group == "preview":  # 3 per look-ahead: name each by its look-ahead in steps
            names += [f"preview_{n}[{i}]" for n in steps for i in range(3)]
        else:
            names += [f"{group}[{i}]" for i in range(stop - start)]
    assert len(names) == policy.actor_observation_size, names
    return names


def _action_note(task: str, bound: float) -> str:
    """What the action elements are, for the header's comment."""
    if task == "paper":
        return (f"action = (a_lin x, y, z [m/s^2], a_ang roll, pitch, yaw [rad/s^2]), each in "
                f"[-{bound:g}, {bound:g}]")
    if task == "quadrotor":
        return (f"action = motor commands u_0..u_3 in [-{bound:g}, {bound:g}]; "
                "f_cmd,i = (u_i + 1) / 2 * f_max,i")
    return f"action in [-{bound:g}, {bound:g}]"


# -- C text -----------------------------------------------------------------------------------------


def _c_float(x: float) -> str:
    """A C float literal that reads back as exactly this float32 (9 significant digits suffice)."""
    if not np.isfinite(np.float32(x)):
        raise ValueError(f"export_c: non-finite value {x} cannot be a C constant")
    text = "%.9g" % float(np.float32(x))
    if "." not in text and "e" not in text:
        text += ".0"
    return text + "f"


def _c_array(name: str, values: np.ndarray, comment: str) -> str:
    """``static const float NAME[n] = {...};`` with ``values`` flattened in C order."""
    flat = _f32(values).ravel()
    lines = [", ".join(_c_float(v) for v in flat[i:i + _VALUES_PER_LINE])
             for i in range(0, len(flat), _VALUES_PER_LINE)]
    body = ",\n    ".join(lines)
    return f"/* {comment} */\nstatic const float {name}[{len(flat)}] = {{\n    {body}\n}};\n"


def _c_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _macro_name(group: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in group).upper()


def _header(policy, actor: _Actor) -> str:
    """The header: what the policy is (digests, task, layout) and the three declarations."""
    import uavjax
    from uavjax.envs.tasks import task_of
    from uavjax.export.common import config_sha256, observation_layout

    task = task_of(policy.env_config).name
    n, k, m = actor.observation_size, actor.window, actor.action_size
    kind = "lstm" if actor.lstm is not None else "mlp"
    cfg, prm = config_sha256(policy), params_sha256(policy)
    ops = operation_counts(policy)
    names = observation_names(policy)
    rate = 1.0 / actor.dt
    table = "\n".join(f" *   [{i:2d}] {name}" for i, name in enumerate(names))
    groups = observation_layout(policy)
    group_macros = "\n".join(
        f"#define {MACRO}_OBS_{_macro_name(g)} {a}  /* first index; {b - a} elements */\n"
        f"#define {MACRO}_OBS_{_macro_name(g)}_SIZE {b - a}" for g, (a, b) in groups.items())
    notes = ""
    if "rotation" in groups:
        notes += " * rotation[3 r + c] = R[r][c], body to world.\n"
    if "preview" in groups:
        notes += (f" * preview_<n>[i] = p_ref((t + n) dt) - p_ref(t dt), n in "
                  f"{tuple(policy.env_config.preview_steps)} steps.\n")
    return f"""\
/* {HEADER}: a uavjax policy's actor as dependency-free C99 (generated by uavjax.export.c
 * {uavjax.__version__}; do not edit: export the policy again).
 *
 * task {task}, algorithm {policy.config.algorithm}, {kind} actor, window k = {k}, dt = {actor.dt:g} s
 * config sha256: {cfg}
 *   (SHA-256 of the canonical JSON, sort_keys, of the policy's TrainConfig.to_dict())
 * params sha256: {prm}
 *   (the params_sha256 of its policy.json)
 *
 * Call uavjax_policy_act once every dt = {actor.dt:g} s ({rate:g} Hz), the rate the policy was
 * trained at, with the newest observation; uavjax_policy_reset once at the start of an episode
 * with the first observation (then act with that same observation). The state is the window of
 * the last k observations: own one uavjax_policy_state per vehicle; nothing else is kept.
 * One call: {ops["macs"]} multiply-accumulates, {ops["expf"]} expf, {ops["tanhf"]} tanhf; no heap, no I/O.
 *
 * Observation: float obs[{n}] (the actor's part; no critic-only extras), index and name:
{table}
{notes} * {_action_note(task, actor.action_bound)}, float action[{m}].
 */
#ifndef {MACRO}_H
#define {MACRO}_H

#ifdef __cplusplus
extern "C" {{
#endif

#define {MACRO}_TASK {_c_string(task)}
#define {MACRO}_ALGORITHM {_c_string(policy.config.algorithm)}
#define {MACRO}_CONFIG_SHA256 {_c_string(cfg)}
#define {MACRO}_PARAMS_SHA256 {_c_string(prm)}
#define {MACRO}_DT {_c_float(actor.dt)}  /* s between two calls of {PREFIX}_act */
#define {MACRO}_WINDOW {k}
#define {MACRO}_OBS_SIZE {n}
#define {MACRO}_ACTION_SIZE {m}
#define {MACRO}_ACTION_BOUND {_c_float(actor.action_bound)}  /* |action[i]| <= this */

/* The observation groups: first index and size. */
{group_macros}

/* The window of the last k observations, oldest first: the policy's carry. */
typedef struct {{
    float window[{MACRO}_WINDOW][{MACRO}_OBS_SIZE];
}} {PREFIX}_state;

extern const char {PREFIX}_config_sha256[65];
extern const char {PREFIX}_params_sha256[65];
extern const char *const {PREFIX}_observation_names[{MACRO}_OBS_SIZE];

/* Start an episode: the window becomes k copies of obs. */
void {PREFIX}_reset({PREFIX}_state *state, const float obs[{MACRO}_OBS_SIZE]);

/* Push obs into the window and write the deterministic action. */
void {PREFIX}_act({PREFIX}_state *state, const float obs[{MACRO}_OBS_SIZE],
                   float action[{MACRO}_ACTION_SIZE]);

#ifdef __cplusplus
}}
#endif

#endif /* {MACRO}_H */
"""


def _weights(actor: _Actor) -> str:
    """The constant arrays; dense kernels transposed to ``[out][in]``, so that every output is one
    contiguous dot product (sequential reads from flash)."""
    parts = [_c_array("FEATURE_SCALE", actor.feature_scale, "each input feature is divided by this")]
    if actor.lstm is not None:
        h = actor.lstm.size
        parts += [_c_array("LSTM_WX", actor.lstm.w_x.T, f"[4H][d], gates i, f, g, o, H = {h}"),
                  _c_array("LSTM_WH", actor.lstm.w_h.T, "[4H][H]"),
                  _c_array("LSTM_B", actor.lstm.b, "[4H]")]
    for j, layer in enumerate(actor.head):
        out, fan_in = layer.kernel.shape[1], layer.kernel.shape[0]
        parts += [_c_array(f"HEAD{j}_W", layer.kernel.T, f"head layer {j}: [{out}][{fan_in}]"),
                  _c_array(f"HEAD{j}_B", layer.bias, f"[{out}]")]
    if actor.velocity_feedback is not None:
        parts.append(_c_array("VELOCITY_FEEDBACK", actor.velocity_feedback,
                              "[3][3]: pre[j] += sum_i v[i] K[i][j], j < 3"))
    return "\n".join(parts)


def _frame_input(actor: _Actor) -> str:
    """``frame_input(state, t, x)``: frame ``t``'s actor input, as ``input_features``."""
    if actor.input_scale is not None:
        return f"""\
/* Frame t's input: the observation divided by its typical magnitude (networks.input_features). */
static void frame_input(const {PREFIX}_state *s, int t, float x[FEATURES])
{{
    int i;
    for (i = 0; i < FEATURES; ++i) x[i] = s->window[t][i] / FEATURE_SCALE[i];
}}
"""
    from uavjax.envs.uav_env import OBSERVATION_LAYOUT as L

    p, ref = L["position"].start, L["target_position"].start
    v0, v1 = L["velocity"].start, L["angular_velocity"].stop
    at_ref, at_delta = 3 + v1 - v0, 6 + v1 - v0  # where p_ref and its displacement go in the input

    def plus(base: int, var: str) -> str:
        return var if base == 0 else f"{base} + {var}"

    return f"""\
/* Frame t's input, networks.frame_features: [p - p_ref, v, attitude, omega, p_ref,
 * (p_ref - previous frame's p_ref) / dt], divided by FEATURE_SCALE; the oldest frame of the window
 * is its own previous (a zero target velocity), as in Python. */
static void frame_input(const {PREFIX}_state *s, int t, float x[FEATURES])
{{
    const float *f = s->window[t];
    const float *previous = s->window[t > 0 ? t - 1 : 0];
    int i;
    for (i = 0; i < 3; ++i) {{
        x[i] = (f[{plus(p, "i")}] - f[{plus(ref, "i")}]) / FEATURE_SCALE[i];
        x[{plus(at_ref, "i")}] = f[{plus(ref, "i")}] / FEATURE_SCALE[{plus(at_ref, "i")}];
        x[{plus(at_delta, "i")}] = ((f[{plus(ref, "i")}] - previous[{plus(ref, "i")}]) / DT)
            / FEATURE_SCALE[{plus(at_delta, "i")}];
    }}
    for (i = {v0}; i < {v1}; ++i) x[{plus(3 - v0, "i")}] = f[i] / FEATURE_SCALE[{plus(3 - v0, "i")}];
}}
"""


_HELPERS = """\
/* y = W x + b with W [n_out][n_in]: the sum first, then the bias, as x @ kernel + bias. */
static void dense(const float *w, const float *b, int n_in, int n_out, const float *x, float *y)
{
    int o, i;
    for (o = 0; o < n_out; ++o) {
        const float *row = w + o * n_in;
        float acc = 0.0f;
        for (i = 0; i < n_in; ++i) acc += row[i] * x[i];
        y[o] = acc + b[o];
    }
}

static void relu(float *x, int n)
{
    int i;
    for (i = 0; i < n; ++i) x[i] = x[i] > 0.0f ? x[i] : 0.0f;
}
"""

_LSTM_CODE = """\
static float sigmoid(float x) { return 1.0f / (1.0f + expf(-x)); }

/* y += W x with W [n_out][n_in] (the recurrent term, added after the input term as in Python). */
static void add_matvec(const float *w, int n_in, int n_out, const float *x, float *y)
{
    int o, i;
    for (o = 0; o < n_out; ++o) {
        const float *row = w + o * n_in;
        float acc = 0.0f;
        for (i = 0; i < n_in; ++i) acc += row[i] * x[i];
        y[o] += acc;
    }
}

/* h = the LSTM's last hidden state over the whole window from h = c = 0 (networks.lstm_last_hidden):
 * the policy re-reads its window at every step, it keeps no LSTM state between steps. */
static void lstm_last_hidden(const uavjax_policy_state *s, float h[LSTM_SIZE])
{
    float c[LSTM_SIZE], z[4 * LSTM_SIZE], x[FEATURES];
    int t, j;
    for (j = 0; j < LSTM_SIZE; ++j) h[j] = c[j] = 0.0f;
    for (t = 0; t < WINDOW; ++t) {
        frame_input(s, t, x);
        dense(LSTM_WX, LSTM_B, FEATURES, 4 * LSTM_SIZE, x, z);
        if (t > 0) add_matvec(LSTM_WH, LSTM_SIZE, 4 * LSTM_SIZE, h, z); /* h = 0 at t = 0 */
        for (j = 0; j < LSTM_SIZE; ++j) {
            float i_gate = sigmoid(z[j]), f_gate = sigmoid(z[LSTM_SIZE + j]);
            float g_gate = tanhf(z[2 * LSTM_SIZE + j]), o_gate = sigmoid(z[3 * LSTM_SIZE + j]);
            c[j] = f_gate * c[j] + i_gate * g_gate;
            h[j] = o_gate * tanhf(c[j]);
        }
    }
}
"""


def _act(actor: _Actor) -> str:
    """``uavjax_policy_act``: push, features (and LSTM), the head with ReLUs, the squashing."""
    widths = [layer.kernel.shape[1] for layer in actor.head]
    head_input = actor.feature_size + (actor.lstm.size if actor.lstm is not None else 0)
    width = max(widths[:-1] + [actor.action_size, head_input])
    if actor.lstm is not None:
        inputs = ("    lstm_last_hidden(state, a);  /* a = [h, newest frame's input] */\n"
                  "    frame_input(state, WINDOW - 1, a + LSTM_SIZE);\n")
        fan_in = "LSTM_SIZE + FEATURES"
    else:
        inputs = "    frame_input(state, WINDOW - 1, a);\n"
        fan_in = "FEATURES"
    layers, src, dst = [], "a", "b"
    for j, out in enumerate(widths):
        layers.append(f"    dense(HEAD{j}_W, HEAD{j}_B, {fan_in}, {out}, {src}, {dst});\n")
        if j + 1 < len(widths):
            layers.append(f"    relu({dst}, {out});\n")
        fan_in, src, dst = str(out), dst, src
    feedback = ""
    if actor.velocity_feedback is not None:
        # The damper reads the newest frame's velocity in m/s (networks._velocity): input x scale.
        feedback = f"""\
    {{
        float x[FEATURES];
        int i;
        frame_input(state, WINDOW - 1, x);
        for (j = 0; j < 3; ++j) {{
            float acc = 0.0f;
            for (i = 0; i < 3; ++i) acc += (x[3 + i] * VELOCITY_SCALE[i]) * VELOCITY_FEEDBACK[3 * i + j];
            {src}[j] += acc;
        }}
    }}
"""
    return f"""\
void {PREFIX}_reset({PREFIX}_state *state, const float obs[OBS_SIZE])
{{
    int t, i;
    for (t = 0; t < WINDOW; ++t)
        for (i = 0; i < OBS_SIZE; ++i) state->window[t][i] = obs[i];
}}

/* The oldest frame drops out, obs becomes the newest (trainer.window_policy). */
static void push({PREFIX}_state *state, const float obs[OBS_SIZE])
{{
    int t, i;
    for (t = 0; t + 1 < WINDOW; ++t)
        for (i = 0; i < OBS_SIZE; ++i) state->window[t][i] = state->window[t + 1][i];
    for (i = 0; i < OBS_SIZE; ++i) state->window[WINDOW - 1][i] = obs[i];
}}

void {PREFIX}_act({PREFIX}_state *state, const float obs[OBS_SIZE], float action[ACTION_SIZE])
{{
    float a[{width}], b[{width}];  /* the layers' activations, in turn */
    int j;
    push(state, obs);
{inputs}{"".join(layers)}{feedback}    for (j = 0; j < ACTION_SIZE; ++j)
        action[j] = ACTION_BOUND * tanhf({src}[j]);
}}
"""


def _names(policy) -> str:
    names = ",\n    ".join(_c_string(x) for x in observation_names(policy))
    return f"const char *const {PREFIX}_observation_names[OBS_SIZE] = {{\n    {names}\n}};\n"


def _source(policy, actor: _Actor) -> str:
    """The implementation: constants, weights, and the step."""
    from uavjax.networks import FRAME_FEATURE_SCALE

    lstm = actor.lstm is not None
    defines = [f"#define OBS_SIZE {MACRO}_OBS_SIZE", f"#define ACTION_SIZE {MACRO}_ACTION_SIZE",
               f"#define WINDOW {MACRO}_WINDOW", f"#define ACTION_BOUND {MACRO}_ACTION_BOUND",
               f"#define FEATURES {actor.feature_size}", f"#define DT {MACRO}_DT"]
    if lstm:
        defines.append(f"#define LSTM_SIZE {actor.lstm.size}")
    extra = ""
    if actor.velocity_feedback is not None:
        extra = _c_array("VELOCITY_SCALE", FRAME_FEATURE_SCALE[3:6], "networks.FRAME_FEATURE_SCALE[3:6]: the velocity in m/s") + "\n"
    return f"""\
/* {SOURCE}: generated by uavjax.export.c; see {HEADER} for the policy it holds. */
#include "{HEADER}"

#include <math.h> /* expf, tanhf only */

{chr(10).join(defines)}

const char {PREFIX}_config_sha256[65] = {MACRO}_CONFIG_SHA256;
const char {PREFIX}_params_sha256[65] = {MACRO}_PARAMS_SHA256;
{_names(policy)}
{_weights(actor)}
{extra}{_frame_input(actor)}
{_HELPERS}
{_LSTM_CODE if lstm else ""}
{_act(actor)}"""


def export_c(policy, out: Path) -> list[Path]:
    """Write ``<out>/uavjax_policy.h`` and ``<out>/uavjax_policy.c`` for ``policy`` (a
    :class:`uavjax.policy.Policy`, MLP or LSTM actor, any task); returns the two paths."""
    from uavjax.io import atomic_write

    actor = _actor(policy)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    header, source = out / HEADER, out / SOURCE
    atomic_write(header, _header(policy, actor))
    atomic_write(source, _source(policy, actor))
    return [header, source]


__all__ = ["HEADER", "SOURCE", "export_c", "observation_names", "operation_counts", "params_sha256"]
