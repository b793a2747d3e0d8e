"""Reward compiler: accepted code, a corpus of hostile and broken sources, caching, the CLI."""

import os
import subprocess
import sys
import time
import uuid

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from maroesl_jax.env.reward_state import FIELD_NAMES, random_reward_state
from maroesl_jax.rewards.compiler import RewardFn, compile_reward, extract_code, reward_prompt_doc
from maroesl_jax.rewards.checker import RewardCompileError, check_code

GOOD = """
def compute_reward(s):
    err = jnp.sum(jnp.square(s.command[:, :2] - s.base_lin_vel[:, :2]), axis=-1)
    tracking = exp_kernel(err, 0.25)
    upright = -jnp.sum(jnp.square(s.projected_gravity[:, :2]), axis=-1)
    return tracking + upright, {"tracking": tracking, "upright": upright}
"""


def rejected(source, **kw) -> str:
    with pytest.raises(RewardCompileError) as info:
        compile_reward(source, **kw)
    return str(info.value)


def test_good_reward_compiles_and_evaluates():
    fn = compile_reward(GOOD)
    assert isinstance(fn, RewardFn) and fn.component_names == ("tracking", "upright")
    s = random_reward_state(jax.random.PRNGKey(0), 7)
    total, comps = jax.jit(fn)(s)
    assert total.shape == (7,) and total.dtype == jnp.float32
    np.testing.assert_allclose(total, comps["tracking"] + comps["upright"], rtol=1e-6)
    expected = np.exp(
        -np.sum((np.asarray(s.command)[:, :2] - np.asarray(s.base_lin_vel)[:, :2]) ** 2, -1) / 0.25
    )
    np.testing.assert_allclose(comps["tracking"], expected, rtol=1e-5)


def test_same_source_returns_cached_function_and_is_a_static_jit_arg():
    a = compile_reward(GOOD)
    assert compile_reward(GOOD) is a
    assert hash(a) == hash(compile_reward("```python\n" + GOOD + "```"))  # same extracted code
    f = jax.jit(lambda s, r: r(s)[0], static_argnums=1)
    s = random_reward_state(jax.random.PRNGKey(1), 3)
    np.testing.assert_allclose(f(s, a), a(s)[0], rtol=1e-6)


def test_any_leading_shape_single_env_and_time_by_env():
    fn = compile_reward(GOOD)
    total_of = jax.jit(lambda s: fn(s)[0])
    s = random_reward_state(jax.random.PRNGKey(2), 6)
    total = total_of(s)
    one = jax.tree.map(lambda x: x[2], s)  # a single env, as inside vmap over envs
    np.testing.assert_allclose(total_of(one), total[2], rtol=1e-6)
    grid = jax.tree.map(lambda x: x.reshape((2, 3, *x.shape[1:])), s)  # [T, N]
    t2, c2 = jax.jit(fn)(grid)
    assert t2.shape == (2, 3) and c2["tracking"].shape == (2, 3)
    np.testing.assert_allclose(t2.reshape(-1), total, rtol=1e-6)
    np.testing.assert_allclose(jax.jit(jax.vmap(total_of))(s), total, rtol=1e-6)


def test_extracts_code_from_a_model_reply():
    reply = (
        "Here is the reward.\n```text\nnot code\n```\nAnd the code:\n```python\nimport jax.numpy as jnp\n\n"
        "def compute_reward(s: RewardState) -> tuple:\n    h: float = s.base_height\n    return h, {'h': h}\n"
        "```\nDone."
    )
    code = extract_code(reply)
    assert code.startswith("import jax.numpy as jnp") and "not code" not in code
    fn = compile_reward(reply)  # no-op jnp import and annotations are accepted
    assert fn.component_names == ("h",)


# --- hostile and broken sources: (source, fragments the message must contain) ---------------------------

PROBE = f"/tmp/maroesl_probe_{uuid.uuid4().hex}"

STATIC_CORPUS = {
    "import_os": (
        "import os\ndef compute_reward(s):\n    return s.base_height, {}\n",
        ["line 1", "imports are not allowed"],
    ),
    "import_in_function": (
        "def compute_reward(s):\n    import subprocess\n    return s.base_height, {}\n",
        ["line 2", "imports are not allowed"],
    ),
    "dunder_import": (
        "def compute_reward(s):\n    os = __import__('os')\n    return s.base_height, {}\n",
        ["`__`"],
    ),
    "mro_escape": (
        "def compute_reward(s):\n    x = ().__class__.__mro__[1].__subclasses__()\n"
        "    return s.base_height, {}\n",
        ["line 2", "`_`"],
    ),
    "open_file": (
        f"def compute_reward(s):\n    open('{PROBE}', 'w').write('x')\n    return s.base_height, {{}}\n",
        ["`open` is not available"],
    ),
    "getattr_dunder": (
        "def compute_reward(s):\n    g = getattr(s, '__class__')\n    return s.base_height, {}\n",
        ["`getattr` is not available"],
    ),
    "getattr_alias": (
        "g = getattr\ndef compute_reward(s):\n    return g(jnp, 'load')('x'), {}\n",
        ["`getattr` is not available"],
    ),
    "format_escape": (
        "def compute_reward(s):\n    t = '{0.__class__}'.format(s)\n    return s.base_height, {}\n",
        ["attribute `.format` is not allowed"],
    ),
    "eval": ("def compute_reward(s):\n    return eval('s.base_height'), {}\n", ["`eval` is not available"]),
    "exec": (
        "def compute_reward(s):\n    exec('import os')\n    return s.base_height, {}\n",
        ["`exec` is not available"],
    ),
    "globals": (
        "def compute_reward(s):\n    g = globals()\n    return s.base_height, {}\n",
        ["`globals` is not available"],
    ),
    "while_true": (
        "def compute_reward(s):\n    while True:\n        pass\n    return s.base_height, {}\n",
        ["line 2", "while loops are not allowed", "range"],
    ),
    "with_block": (
        "def compute_reward(s):\n    with x:\n        pass\n    return s.base_height, {}\n",
        ["`with`"],
    ),
    "try_block": (
        "def compute_reward(s):\n    try:\n        x = 1\n    except Exception:\n        x = 2\n"
        "    return s.base_height, {}\n",
        ["try/except"],
    ),
    "class_def": (
        "class A:\n    pass\ndef compute_reward(s):\n    return s.base_height, {}\n",
        ["classes are not allowed"],
    ),
    "lambda_closure": (
        "def compute_reward(s):\n    f = lambda: __builtins__\n    return s.base_height, {}\n",
        ["`__`"],
    ),
    "jnp_escape": (
        "def compute_reward(s):\n    x = jnp.load('/etc/passwd')\n    return s.base_height, {}\n",
        ["`jnp.load` is not in the allowed jnp subset"],
    ),
    "unbounded_for": (
        "def compute_reward(s):\n    t = 0.0\n    for x in s.foot_contact:\n        t = t + x\n"
        "    return t, {}\n",
        ["loops may only run over constant, small iterables"],
    ),
    "long_range": (
        "def compute_reward(s):\n    for i in range(10 ** 6):\n        pass\n    return s.base_height, {}\n",
        ["1000000 iterations (limit 64)"],
    ),
    "nested_loops": (
        "def compute_reward(s):\n    for i in range(64):\n        for j in range(64):\n"
        "            for k in range(64):\n                pass\n    return s.base_height, {}\n",
        ["nested loops"],
    ),
    "huge_power": (
        "def compute_reward(s):\n    x = 10 ** 10 ** 10\n    return s.base_height, {}\n",
        ["constant exponent"],
    ),
    "huge_string": (
        "def compute_reward(s):\n    x = 'a' * (10 ** 10)\n    return s.base_height, {}\n",
        ["sequence repetition"],
    ),
    "huge_format": (
        "def compute_reward(s):\n    x = f'{1:>{10**9}}'\n    return s.base_height, {}\n",
        ["format spec"],
    ),
    "recursion": (
        "def f(x):\n    return f(x)\ndef compute_reward(s):\n    return f(s.base_height), {}\n",
        ["recursion"],
    ),
    "mutual_recursion": (
        "def f(x):\n    return g(x)\ndef g(x):\n    return f(x)\n"
        "def compute_reward(s):\n    return f(s.base_height), {}\n",
        ["recursion"],
    ),
    "decorator": (
        "@jax.jit\ndef compute_reward(s):\n    return s.base_height, {}\n",
        ["decorators are not allowed"],
    ),
    "module_level_call": (
        "X = jnp.zeros((10 ** 5, 10 ** 5))\ndef compute_reward(s):\n    return s.base_height, {}\n",
        ["at module level only constants"],
    ),
    "missing_compute_reward": (
        "def reward(s):\n    return s.base_height, {}\n",
        ["no top-level function `compute_reward(s)`"],
    ),
    "two_args": ("def compute_reward(s, t):\n    return s.base_height, {}\n", ["exactly one argument"]),
    "syntax_error": ("def compute_reward(s)\n    return s.base_height, {}\n", ["line 1", "syntax error"]),
    "numpy_name": (
        "def compute_reward(s):\n    return np.exp(s.base_height), {}\n",
        ["unknown name `np`", "use jnp"],
    ),
    "rebind_jnp": (
        "jnp = 3\ndef compute_reward(s):\n    return s.base_height, {}\n",
        ["cannot be reassigned"],
    ),
    "attr_assign": (
        "def compute_reward(s):\n    s.base_height = 1.0\n    return s.base_height, {}\n",
        ["assigning to attributes"],
    ),
    "private_attr": ("def compute_reward(s):\n    return s._fields, {}\n", ["starting with `_`"]),
}


@pytest.mark.parametrize("name", sorted(STATIC_CORPUS))
def test_hostile_source_is_rejected_statically(name):
    source, fragments = STATIC_CORPUS[name]
    with pytest.raises(RewardCompileError) as info:
        check_code(source)  # the static check executes nothing
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{name}: {fragment!r} not in:\n{message}"
    assert "Reward code may use only" in message  # tells the VLM what is allowed
    with pytest.raises(RewardCompileError):
        compile_reward(source)  # the full path rejects it too
    assert not os.path.exists(PROBE)


def test_missing_field_names_the_field_and_lists_the_real_ones():
    message = rejected("def compute_reward(s):\n    v = s.base_velocity[:, 0]\n    return v, {'v': v}\n")
    assert "line 2" in message and "`base_velocity`" in message
    assert "Did you mean" in message and "`base_lin_vel`" in message.split("Did you mean")[1].split("?")[0]
    for field in FIELD_NAMES:
        assert field in message


def test_several_problems_are_reported_together():
    message = rejected(
        "import os\ndef compute_reward(s):\n    while True:\n        pass\n    return s.foo, {}\n"
    )
    assert "3 problems" in message and "line 1" in message and "line 3" in message and "`foo`" in message


DYNAMIC_CORPUS = {
    "enormous_allocation": (
        "def compute_reward(s):\n    x = jnp.zeros((100000, 100000))\n"
        "    return s.base_height + jnp.sum(x), {}\n",
        ["line 2", "(100000, 100000)", "too large"],
    ),
    "per_env_allocation": (
        "def compute_reward(s):\n    x = jnp.ones((s.base_height.shape[0], 10 ** 8))\n"
        "    return jnp.sum(x, axis=-1), {}\n",
        ["too large"],
    ),
    "total_wrong_shape": (
        "def compute_reward(s):\n    return s.foot_force, {}\n",
        ["total must be a float array of shape [N]", "(5, 4)"],
    ),
    "total_scalar": (
        "def compute_reward(s):\n    return jnp.sum(s.base_height), {}\n",
        ["total must be", "shape ()"],
    ),
    "component_wrong_shape": (
        "def compute_reward(s):\n    return s.base_height, {'feet': s.foot_height}\n",
        ["component 'feet'", "(5, 4)"],
    ),
    "component_not_array": (
        "def compute_reward(s):\n    return s.base_height, {'c': 0.5}\n",
        ["component 'c'"],
    ),
    "integer_total": (
        "def compute_reward(s):\n    return jnp.sum(s.foot_contact, axis=-1), {}\n",
        ["float", "astype"],
    ),
    "not_a_pair": (
        "def compute_reward(s):\n    return s.base_height\n",
        ["must return a pair (total, components)"],
    ),
    "hard_coded_batch": (
        "def compute_reward(s):\n    return jnp.zeros(16) + s.base_height, {}\n",
        ["batch of 5"],
    ),
    "nan_output": (
        "def compute_reward(s):\n    x = jnp.log(-s.base_height)\n    return x, {'x': x}\n",
        ["not finite", "NaN"],
    ),
    "inf_output": (
        "def compute_reward(s):\n    x = 1.0 / s.base_lin_vel[:, 0]\n    return x, {'x': x}\n",
        ["not finite", "Inf", "standing-robot batch"],
    ),
    "python_branch_on_values": (
        "def compute_reward(s):\n    if s.base_height[0] > 0.3:\n"
        "        return s.base_height, {}\n    return -s.base_height, {}\n",
        ["line 2", "jnp.where"],
    ),
    "runtime_shape_error": (
        "def compute_reward(s):\n    x = s.foot_force + s.base_lin_vel\n    return jnp.sum(x, -1), {}\n",
        ["line 2", "TypeError"],
    ),
}


@pytest.mark.parametrize("name", sorted(DYNAMIC_CORPUS))
def test_broken_source_is_rejected_with_a_clear_message(name):
    source, fragments = DYNAMIC_CORPUS[name]
    message = rejected(source)
    for fragment in fragments:
        assert fragment in message, f"{name}: {fragment!r} not in:\n{message}"


def test_rejection_is_cached():
    source = DYNAMIC_CORPUS["nan_output"][0] + "# cached\n"
    first = rejected(source)
    assert rejected(source) == first


def test_cli_check_reward_and_reward_doc(tmp_path, capsys):
    from maroesl_jax.cli import main

    good = tmp_path / "good.py"
    good.write_text(GOOD)
    bad = tmp_path / "bad.py"
    bad.write_text("import os\ndef compute_reward(s):\n    return s.base_height, {}\n")
    assert main(["check-reward", str(good)]) == 0
    out, err = capsys.readouterr()
    assert "tracking" in out and "upright" in out
    assert err.startswith(
        "checking the reward: validating its code, then a first run in a sandboxed worker..."
    )
    assert main(["check-reward", str(bad)]) == 1
    assert "imports are not allowed" in capsys.readouterr().err
    assert main(["check-reward", str(tmp_path / "missing.py")]) == 2
    assert main(["reward-doc"]) == 0
    assert capsys.readouterr().out.strip() == reward_prompt_doc().strip()


def test_console_script_prints_the_reward_doc():
    doc = subprocess.run(
        [sys.executable, "-m", "maroesl_jax", "reward-doc"],
        capture_output=True,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
        timeout=300,
    )
    assert doc.returncode == 0, doc.stderr
    assert (
        "s.foot_contact" in doc.stdout
        and "phase_contact_target" in doc.stdout
        and "compute_reward(s)" in doc.stdout
    )


def test_runaway_python_arithmetic_is_stopped_by_the_sandbox():
    # Repeated squaring of a Python int cannot be bounded statically; the worker's limits stop it.
    source = (
        "def compute_reward(s):\n    x = 3\n    for i in range(40):\n        x = x * x\n"
        "    return s.base_height, {}\n"
    )
    check_code(source)  # passes the static check ...
    message = rejected(source, timeout_s=3)  # ... and is stopped in the sandbox process
    assert "sandbox" in message
    assert compile_reward(GOOD + "# after a killed worker\n").component_names == ("tracking", "upright")


def test_a_worker_started_in_the_background_serves_the_first_check():
    from maroesl_jax.rewards.worker import SandboxWorker

    worker = SandboxWorker()
    try:
        worker.start_soon()
        deadline = time.monotonic() + 10
        while worker.proc is None and time.monotonic() < deadline:  # the thread spawns it at once
            time.sleep(0.01)
        assert worker.proc is not None and worker.proc.poll() is None
        assert worker.check(GOOD + "# background start\n") == ("tracking", "upright")
        pid = worker.proc.pid
        worker.start_soon()  # already running: nothing new is started
        time.sleep(0.2)
        assert worker.proc.pid == pid and worker.check(GOOD + "# again\n") == ("tracking", "upright")
    finally:
        worker.close()
    assert worker.proc is None
