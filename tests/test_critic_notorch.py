"""Without torch the package imports, and building the critic names the extra to install."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120
    )


def test_import_is_light_and_critic_needs_the_extra():
    # A meta-path finder that pretends torch is not installed (fresh interpreter: nothing cached).
    code = """
        import sys, importlib.abc
        class NoTorch(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "torch" or name.startswith("torch."):
                    raise ImportError("No module named 'torch' (simulated)")
                return None
        sys.meta_path.insert(0, NoTorch())
        import trace_forecast, trace_forecast.critic
        from trace_forecast.critic import CriticConfig, load_critic
        from trace_forecast.critic.toy import toy_scenario
        from trace_forecast.errors import MissingExtra
        assert "torch" not in sys.modules
        for make in (lambda: trace_forecast.critic.CounterfactualCritic(CriticConfig()), load_critic):
            try:
                make()
            except MissingExtra as e:
                msg = str(e)
                assert "pip install 'trace-forecast[critic]'" in msg and "torch" in msg, msg
                assert "counterfactual critic" in msg, msg
            else:
                raise AssertionError("no MissingExtra")
        print("OK")
    """
    r = _run(code)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr


def test_plain_import_does_not_load_torch():
    r = _run("""
        import sys, trace_forecast, trace_forecast.critic, trace_forecast.cli.critic_cmds
        assert "torch" not in sys.modules, "torch imported at package import"
        print("OK")
    """)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr
