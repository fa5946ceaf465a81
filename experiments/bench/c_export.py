"""Footprint and speed of the C export (:mod:`uavjax.export.c`) of the default-size actors.

``python -m experiments.bench.c_export [--out docs/data/c_export_<date>.json] [--iterations 20000]``

For the quadrotor TD3 actor (``presets.load("td3", "quadrotor")``: MLP 34-64-64-4) and the paper's
TD3-LSTM-BC actor (``presets.load("td3_lstm_bc")``: LSTM 32 over a window of 2, head 50-64-64-6), with
freshly initialised parameters (``actor_init_scale=0.01``, so the last layer is not zero; the sizes
are the presets'):

* bytes: ``size`` of the ``-Os`` object of ``uavjax_policy.c`` for this host (x86-64), and, where
  ``arm-none-eabi-gcc`` is installed, for a Cortex-M4F (``-mcpu=cortex-m4 -mfpu=fpv4-sp-d16
  -mfloat-abi=hard -Os``): the object, the stack frames (``-fstack-usage``) and what linking it with
  newlib-nano's libm adds to an empty program (``--gc-sections``);
* time: a C loop calling ``uavjax_policy_act`` on observations of env resets (random starts), ``-O2``
  on this host, best and median of ``--reps`` timed runs, with the load average beside it;
* a cycle estimate for a 168 MHz Cortex-M4F (the Crazyflie 2.x's STM32F405) from the operation
  counts: an estimate, not a measurement.
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import shutil
import statistics
import subprocess
import tempfile
from pathlib import Path

import numpy as np

ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-Os"]
CLOCK_HZ = 168e6  # STM32F405
FLASH_BYTES, RAM_BYTES, STEP_S = 1 << 20, 192 * 1024, 0.002  # STM32F405; a 500 Hz control loop
# Cortex-M4F cycles per multiply-accumulate in dense()'s inner loop (2 VLDM, VMLA, CMP, BNE taken:
# about 10 by the core's instruction timings; up to 14 with flash wait states behind the ART
# accelerator), and per expf / tanhf call (newlib's single-precision fdlibm code with a VDIV).
MAC_CYCLES = (10, 14)
TRANSCENDENTAL_CYCLES = (100, 300)

BENCH_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "uavjax_policy.h"

/* argv: observations file (float32 [n][OBS_SIZE]), n, iterations, repetitions; prints ns per call. */
int main(int argc, char **argv)
{
    static float obs[256][UAVJAX_POLICY_OBS_SIZE];
    float action[UAVJAX_POLICY_ACTION_SIZE];
    volatile float sink = 0.0f; /* keeps the calls from being optimised away */
    uavjax_policy_state state;
    long n, iterations, reps, r, i;
    FILE *in;
    if (argc != 5) return 2;
    n = atol(argv[2]); iterations = atol(argv[3]); reps = atol(argv[4]);
    if (n < 1 || n > 256 || !(in = fopen(argv[1], "rb"))) return 3;
    if (fread(obs, sizeof obs[0], (size_t)n, in) != (size_t)n) return 4;
    uavjax_policy_reset(&state, obs[0]);
    for (r = 0; r < reps; ++r) {
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (i = 0; i < iterations; ++i) {
            uavjax_policy_act(&state, obs[i % n], action);
            sink += action[0];
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        printf("%.1f\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / iterations);
    }
    return 0;
}
"""

LINK_C = r"""
#include "uavjax_policy.h"
volatile float sink;
uavjax_policy_state state; /* external: kept in both builds, so the difference is the policy's */

int main(void)
{
    float obs[UAVJAX_POLICY_OBS_SIZE] = {0}, action[UAVJAX_POLICY_ACTION_SIZE];
#ifdef WITH_POLICY
    uavjax_policy_reset(&state, obs);
    uavjax_policy_act(&state, obs, action);
#else
    action[0] = obs[0] + state.window[0][0];
#endif
    sink = action[0];
    return 0;
}
"""


def _policies(tmp: Path) -> dict:
    """The two default-size policies, saved and loaded back (as a deployment would find them)."""
    import jax
    import jax.numpy as jnp

    from uavjax import presets
    from uavjax.agents.td3 import make_agent
    from uavjax.policy import load_policy, save_policy

    out = {}
    for name, config in {"quadrotor_td3": presets.load("td3", "quadrotor", actor_init_scale=0.01),
                         "paper_td3_lstm_bc": presets.load("td3_lstm_bc", actor_init_scale=0.01)}.items():
        agent = make_agent(config)
        params = agent.actor.init(jax.random.PRNGKey(0),
                                  jnp.zeros((1, agent.window, agent.observation_size), jnp.float32))
        out[name] = load_policy(save_policy(tmp / name / "policy", config, params))
    return out


def _reset_observations(policy, n: int = 200) -> np.ndarray:
    """``[n, actor obs]`` first observations of ``n`` episodes with random starts."""
    import jax

    from uavjax.envs.tasks import task_of

    random_start = {"paper": "random_offset", "quadrotor": "random"}[task_of(policy.env_config).name]
    env_config = policy.env_config.replace(initial_state=random_start)
    env = task_of(env_config).make_env(env_config)
    obs = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n)).obs
    return np.asarray(obs, np.float32)[:, :policy.actor_observation_size]


def _run(cmd: list[str], **kw) -> str:
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw).stdout


def _size(tool: str, path: Path) -> dict:
    """Berkeley ``size``: text (code and constants: flash), data (flash and RAM), bss (RAM)."""
    text, data, bss = (int(x) for x in _run([tool, str(path)]).splitlines()[1].split()[:3])
    return {"text": text, "data": data, "bss": bss}


def _stack_bound(su_file: Path) -> int:
    """The sum of every function's frame (``-fstack-usage``): no recursion, so a bound on the chain."""
    return sum(int(line.split("\t")[1]) for line in su_file.read_text().splitlines() if line.strip())


def _host(directory: Path, obs: np.ndarray, iterations: int, reps: int) -> dict:
    gcc = shutil.which("gcc")
    obj = directory / "host.o"
    source = directory / "uavjax_policy.c"
    _run([gcc, "-std=c99", "-Os", "-Wall", "-Werror", "-c", str(source), "-o", str(obj)])
    (directory / "bench.c").write_text(BENCH_C)
    binary = directory / "bench"
    _run([gcc, "-std=c99", "-O2", "-Wall", "-Werror", f"-I{directory}", str(directory / "bench.c"),
          str(source), "-o", str(binary), "-lm"])
    np.ascontiguousarray(obs, np.float32).tofile(directory / "obs.bin")
    load_before = os.getloadavg()
    out = _run([str(binary), str(directory / "obs.bin"), str(len(obs)), str(iterations), str(reps)])
    load_after = os.getloadavg()
    ns = [float(x) for x in out.split()]
    return {"object_Os": _size(shutil.which("size"), obj),
            "time_per_call_us_O2": {"best": min(ns) / 1e3, "median": statistics.median(ns) / 1e3,
                                    "reps": reps, "iterations": iterations},
            "load_average_before": [round(x, 2) for x in load_before],
            "load_average_after": [round(x, 2) for x in load_after]}


def _arm(directory: Path) -> dict | None:
    gcc, size = shutil.which("arm-none-eabi-gcc"), shutil.which("arm-none-eabi-size")
    if gcc is None or size is None:
        return None
    source = directory / "uavjax_policy.c"
    obj = directory / "arm.o"
    _run([gcc, "-std=c99", *ARM_FLAGS, "-Wall", "-Werror", "-fstack-usage", "-c", str(source),
          "-o", str(obj)], cwd=directory)
    (directory / "link.c").write_text(LINK_C)
    link = [gcc, "-std=c99", *ARM_FLAGS, f"-I{directory}", "-ffunction-sections", "-fdata-sections",
            "-Wl,--gc-sections", "--specs=nano.specs", "--specs=nosys.specs"]
    _run(link + ["-DWITH_POLICY", str(directory / "link.c"), str(source), "-lm",
                 "-o", str(directory / "with.elf")])
    _run(link + [str(directory / "link.c"), "-o", str(directory / "without.elf")])
    with_, without = _size(size, directory / "with.elf"), _size(size, directory / "without.elf")
    added = {k: with_[k] - without[k] for k in with_}
    return {"compiler": _run([gcc, "--version"]).splitlines()[0], "flags": ARM_FLAGS,
            "object_Os": _size(size, obj), "stack_bytes_bound": _stack_bound(directory / "arm.su"),
            "linked_with_newlib_nano_libm_added": added}


def _estimate(ops: dict) -> dict:
    """Cycles and time of one call on a 168 MHz Cortex-M4F, low and high, from the operation counts."""
    calls = ops["expf"] + ops["tanhf"]
    cycles = [ops["macs"] * m + calls * t for m, t in zip(MAC_CYCLES, TRANSCENDENTAL_CYCLES)]
    return {"estimate": True, "clock_hz": CLOCK_HZ, "cycles_per_mac": list(MAC_CYCLES),
            "cycles_per_expf_or_tanhf": list(TRANSCENDENTAL_CYCLES), "cycles": cycles,
            "time_ms": [c / CLOCK_HZ * 1e3 for c in cycles],
            "share_of_2ms_step": [c / CLOCK_HZ / STEP_S for c in cycles]}


def _fits(entry: dict) -> dict:
    """Against the STM32F405: flash and RAM of the Cortex-M4F build (the host build where none)."""
    arm = entry.get("cortex_m4f")
    if arm:
        added = arm["linked_with_newlib_nano_libm_added"]
        flash = added["text"] + added["data"]
        ram = added["data"] + added["bss"] + arm["stack_bytes_bound"]
    else:
        size = entry["host"]["object_Os"]
        flash, ram = size["text"] + size["data"], size["data"] + size["bss"]
    ram += entry["state_bytes"]
    slowest_ms = entry["cortex_m4f_estimate"]["time_ms"][1]
    return {"flash_bytes": flash, "flash_share": flash / FLASH_BYTES, "ram_bytes": ram,
            "ram_share": ram / RAM_BYTES, "estimated_time_ms_high": slowest_ms,
            "fits": flash < FLASH_BYTES and ram < RAM_BYTES and slowest_ms < STEP_S * 1e3}


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.bench.c_export", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=None, help="the JSON to write (default: print only)")
    parser.add_argument("--iterations", type=int, default=20000, help="calls per timed run")
    parser.add_argument("--reps", type=int, default=7, help="timed runs")
    args = parser.parse_args(argv)
    if shutil.which("gcc") is None:
        raise SystemExit("gcc is not installed")
    import jax

    from uavjax.export.c import export_c, operation_counts
    from uavjax.io import write_json

    results = {"date": datetime.date.today().isoformat(), "host_cpu": _cpu(), "cores": os.cpu_count(),
               "host_compiler": _run(["gcc", "--version"]).splitlines()[0], "policies": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, policy in _policies(Path(tmp)).items():
            directory = Path(tmp) / name / "c"
            export_c(policy, directory)
            ops = operation_counts(policy)
            entry = {"config": f"{policy.config.algorithm} on {type(policy.env_config).__name__}",
                     "window": policy.window, "observation_size": policy.actor_observation_size,
                     "action_size": policy.agent.action_size, "dt": policy.dt, "operations": ops,
                     "state_bytes": 4 * policy.window * policy.actor_observation_size,
                     "weights_bytes": 4 * sum(int(np.size(x)) for x in jax.tree.leaves(policy.params)),
                     "host": _host(directory, _reset_observations(policy), args.iterations, args.reps),
                     "cortex_m4f": _arm(directory), "cortex_m4f_estimate": _estimate(ops)}
            entry["stm32f405"] = _fits(entry)
            results["policies"][name] = entry
            print(name, re.sub(r"\s+", " ", str({k: entry[k] for k in ("operations", "host", "stm32f405")})))
    if args.out is not None:
        write_json(args.out, results)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
