"""The unrolled LSTM encoder against flax's ``nn.RNN(nn.OptimizedLSTMCell)`` (the module LSTMActor used
before, whose parameters saved policies and checkpoints hold) and against the LSTM equations in numpy."""
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax.networks import MLP, LSTMActor, LSTMEncoder, frame_features, lstm_last_hidden


class FlaxRNNActor(LSTMActor):
    """LSTMActor as it was: the LSTM is flax's scanned ``nn.RNN(nn.OptimizedLSTMCell)``."""

    def setup(self):
        self.rnn = nn.RNN(nn.OptimizedLSTMCell(self.lstm_size))
        self.head = MLP(self.hidden, 6, self.last_layer_scale)

    def encode(self, window):
        x = frame_features(window, self.dt)
        lead = x.shape[:-2]
        h = self.rnn(x.reshape((-1,) + x.shape[-2:]))[:, -1, :]
        return h.reshape(lead + (self.lstm_size,))


# Random data from numpy: eager jax.random calls would compile a program per shape.
def windows(seed, lead, k):
    """Observation-like windows: states of order one, a target that moves a few cm per frame (so the
    Δp_ref/dt feature is O(1) and the gates are not saturated)."""
    rng = np.random.default_rng(seed)
    state = 0.5 * rng.standard_normal(lead + (k, 12))
    target = rng.standard_normal(lead + (1, 3)) + 0.05 * np.cumsum(rng.standard_normal(lead + (k, 3)), axis=-2)
    return np.concatenate([state, target], axis=-1).astype(np.float32)


def random_params(module, x, seed, scale=0.3):
    """``module``'s parameter tree (from abstract evaluation: nothing to compile) filled with random
    values, biases included, so that a wrong gate order or a dropped bias cannot hide behind zeros."""
    rng = np.random.default_rng(seed)
    shapes = jax.eval_shape(module.init, jax.random.PRNGKey(0), x)
    return jax.tree.map(lambda s: (scale * rng.standard_normal(s.shape)).astype(np.float32), shapes)


@pytest.mark.parametrize("lstm_size,k", [(32, 8), (5, 3)])
def test_init_gives_flax_rnn_parameters(lstm_size, k):
    """Same tree (names, shapes) and the same values for the same key: old checkpoints load and
    a fresh run initialises exactly as before."""
    window = jnp.zeros((1, k, 15))
    new, old = LSTMActor(lstm_size=lstm_size), FlaxRNNActor(lstm_size=lstm_size)
    init_new, init_old = jax.jit(new.init), jax.jit(old.init)
    for seed in (0, 7):
        p_new = init_new(jax.random.PRNGKey(seed), window)
        p_old = init_old(jax.random.PRNGKey(seed), window)
        assert jax.tree.structure(p_new) == jax.tree.structure(p_old)
        jax.tree.map(np.testing.assert_array_equal, p_new, p_old)
    cell = p_new["params"]["rnn"]["cell"]
    assert sorted(cell) == ["hf", "hg", "hi", "ho", "if", "ig", "ii", "io"]
    assert cell["ii"]["kernel"].shape == (18, lstm_size) and "bias" not in cell["ii"]
    assert cell["hi"]["kernel"].shape == (lstm_size, lstm_size) and cell["hi"]["bias"].shape == (lstm_size,)
    p0 = init_new(jax.random.PRNGKey(0), window)
    assert not np.allclose(p0["params"]["rnn"]["cell"]["ii"]["kernel"], cell["ii"]["kernel"])


@pytest.mark.parametrize("k,lead", [(1, (5,)), (2, ()), (8, (2, 3))])
def test_outputs_and_gradients_match_flax_rnn(k, lead):
    new, old = LSTMActor(lstm_size=8, hidden=(16,)), FlaxRNNActor(lstm_size=8, hidden=(16,))
    params = random_params(old, jnp.zeros((1, k, 15)), seed=k)
    window = windows(10 + k, lead, k)
    # A loss that weighs every output element differently, so that no gradient term can cancel.
    rng = np.random.default_rng(20 + k)
    weights, h_weights = rng.standard_normal(lead + (6,)), rng.standard_normal(lead + (8,))

    def outputs(module):
        def loss(p, w):
            return (jnp.sum(weights * module.apply(p, w))
                    + jnp.sum(h_weights * module.apply(p, w, method="encode")))

        def f(p, w):  # one program per module: compiling is what costs time here
            return module.apply(p, w, method="encode"), module.apply(p, w), jax.grad(loss, (0, 1))(p, w)
        return jax.jit(f)(params, window)

    (h_new, a_new, g_new), (h_old, a_old, g_old) = outputs(new), outputs(old)
    assert h_new.shape == lead + (8,) and a_new.shape == lead + (6,)
    np.testing.assert_allclose(h_new, h_old, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(a_new, a_old, rtol=1e-5, atol=1e-6)
    assert jax.tree.structure(g_new) == jax.tree.structure(g_old)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5), g_new, g_old)
    if k > 1:  # the recurrent kernels only matter from the second frame on
        assert np.abs(np.asarray(g_new[0]["params"]["rnn"]["cell"]["hf"]["kernel"])).max() > 1e-3
    assert np.abs(np.asarray(g_new[1])).max() > 1e-3  # the window gradient is not trivially zero


def np_lstm(cell, x):
    """The LSTM equations, one gate at a time, in float64: ``x [N, k, d] -> h_k [N, H]``."""
    f64 = lambda a: np.asarray(a, np.float64)  # noqa: E731
    sigmoid = lambda v: 1.0 / (1.0 + np.exp(-v))  # noqa: E731
    n, k, _ = x.shape
    hidden = cell["hi"]["kernel"].shape[0]
    h, c = np.zeros((n, hidden)), np.zeros((n, hidden))

    def pre(gate, xt):
        return xt @ f64(cell[f"i{gate}"]["kernel"]) + h @ f64(cell[f"h{gate}"]["kernel"]) + f64(cell[f"h{gate}"]["bias"])

    for t in range(k):
        xt = f64(x[:, t])
        i, f, g, o = sigmoid(pre("i", xt)), sigmoid(pre("f", xt)), np.tanh(pre("g", xt)), sigmoid(pre("o", xt))
        c = f * c + i * g
        h = o * np.tanh(c)
    return h


@pytest.mark.parametrize("k", [1, 4])
def test_encoder_matches_numpy_equations(k):
    encoder = LSTMEncoder(6)
    x = np.random.default_rng(3).standard_normal((7, k, 5)).astype(np.float32)
    params = random_params(encoder, x, seed=5, scale=0.5)
    np.testing.assert_allclose(jax.jit(encoder.apply)(params, x), np_lstm(params["params"]["cell"], np.asarray(x)),
                               rtol=1e-5, atol=1e-6)

    # The actor's encode is this encoder over the frame features, for any leading axes.
    actor = LSTMActor(lstm_size=6)
    window = windows(6, (2, 3), k)
    actor_params = random_params(actor, window, seed=8)
    features = np.asarray(jax.jit(frame_features, static_argnums=1)(window, actor.dt)).reshape(6, k, 18)
    expected = np_lstm(actor_params["params"]["rnn"]["cell"], features).reshape(2, 3, 6)
    encode = jax.jit(lambda p, w: actor.apply(p, w, method="encode"))
    np.testing.assert_allclose(encode(actor_params, window), expected, rtol=1e-5, atol=1e-6)


def test_lstm_last_hidden_rejects_mismatched_shapes():
    w_x, w_h, b = jnp.zeros((18, 16)), jnp.zeros((4, 16)), jnp.zeros((16,))
    assert lstm_last_hidden(w_x, w_h, b, jnp.zeros((3, 2, 18))).shape == (3, 4)
    with pytest.raises(ValueError, match="w_x"):
        lstm_last_hidden(w_x, w_h, b, jnp.zeros((3, 2, 17)))
    with pytest.raises(ValueError, match="expected x"):
        lstm_last_hidden(w_x, w_h, b, jnp.zeros((2, 18)))
    with pytest.raises(ValueError, match="b"):
        lstm_last_hidden(w_x, w_h, jnp.zeros((12,)), jnp.zeros((3, 2, 18)))
