"""Only those allowed command the arm: authentication, access control, TLS, each party its
own process on loopback.

One launcher runs the arm's part of the default graph (krc_sim, fri, fri_bridge,
strategy: setpoints flow) with security on; monitors, operators and forgers are separate
client processes, and what they achieved is checked from yet another process.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from duav.security.credentials import load_users, security_dir, tls_files
from tests.conftest import REPO, LauncherProc, free_port

pytestmark = pytest.mark.integration

ZCLIENT = REPO / "tests" / "fixtures" / "zclient.py"


class Arm:
    def __init__(self, lp: LauncherProc, port: int, tls_port: int) -> None:
        self.lp, self.port, self.tls_port = lp, port, tls_port
        self.ep = f"tcp/127.0.0.1:{port}"
        self.tls_ep = f"tls/127.0.0.1:{tls_port}"
        self.users = load_users(security_dir())


@pytest.fixture(scope="module")
def arm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Arm]:
    zport, tport, udp = free_port(), free_port(), free_port()
    doc = yaml.safe_load((REPO / "graph.yaml").read_text())
    doc["zenoh"]["listen"] = [f"tcp/127.0.0.1:{zport}", f"tls/127.0.0.1:{tport}"]
    g = tmp_path_factory.mktemp("sec") / "graph.yaml"
    g.write_text(yaml.safe_dump(doc, sort_keys=False))
    lp = LauncherProc(str(g), "--only", "krc_sim", "fri", "fri_bridge", "strategy",
                      "--no-record", "--status-period", "0", "--keep-running",
                      "--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
                      "--set", f"fri.shm_name=duav_fri_sec_{udp}",
                      "--set", f"fri_bridge.shm_name=duav_fri_sec_{udp}")
    try:
        lp.wait_for("ready in", timeout=120)
        assert "security on" in lp.output, lp.output
        yield Arm(lp, zport, tport)
    finally:
        lp.stop()


def monitor(ep: str, *args: str, env_dir: Path | None = None,
            timeout: float = 90) -> subprocess.CompletedProcess[str]:
    import os

    env = dict(os.environ)
    if env_dir is not None:
        env["DUAV_SECURITY_DIR"] = str(env_dir)
    return subprocess.run([sys.executable, "-m", "duav.monitor", "--connect", ep, *args],
                          capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env,
                          stdin=subprocess.DEVNULL)


def zclient(ep: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, str(ZCLIENT), ep, *args], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL)


def result(p: subprocess.Popen[str], timeout: float = 90) -> dict:
    out, err = p.communicate(timeout=timeout)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, f"no result; stdout {out!r} stderr {err[-2000:]!r}"
    return json.loads(lines[-1])


def overlap_s(a: dict, b: dict) -> float:
    return min(a["t1"], b["t1"]) - max(a["t0"], b["t0"])


def creds(arm: Arm, user: str) -> list[str]:
    return ["--user", user, "--password", arm.users[user]]


def get_param(arm: Arm, node: str, name: str) -> object:
    r = monitor(arm.ep, "--user", "monitor", "get", node)
    assert r.returncode == 0, r.stderr
    return yaml.safe_load(r.stdout)[node][name]


def test_no_credentials_are_refused(arm: Arm, tmp_path: Path) -> None:
    r = monitor(arm.ep, "--once", "--wait", "0.5", env_dir=tmp_path)  # no credentials there
    assert r.returncode == 2
    assert "refused the session" in r.stderr and "requires a user and password" in r.stderr
    got = result(zclient(arm.ep, "keys", "duav", "0.5"))
    assert "refused" in got["error"]


def test_wrong_password_is_refused_with_a_clear_message(arm: Arm) -> None:
    r = monitor(arm.ep, "--user", "operator", "--password", "not-the-password", "get")
    assert r.returncode == 2
    assert "refused the session for user 'operator'" in r.stderr
    assert "wrong user or password" in r.stderr


def test_monitor_sees_everything_and_changes_nothing(arm: Arm) -> None:
    before = get_param(arm, "strategy", "d_prey_m")
    # Another process watches the arm's keys while the monitor tries everything.
    watcher = zclient(arm.ep, *creds(arm, "monitor"), "keys", "duav", "8")
    forger = zclient(arm.ep, *creds(arm, "monitor"), "put", "duav/arm/setpoint", "5")
    r_set = monitor(arm.ep, "--user", "monitor", "set", "strategy.d_prey_m", "0.3")
    r_cmd = monitor(arm.ep, "--user", "monitor", "command", "idle")
    r_fri = monitor(arm.ep, "--user", "monitor", "set", "fri_bridge.request", "monitor")
    forged = result(forger)
    seen = result(watcher)
    assert forged["put"] > 50  # the forger believed it published...
    assert overlap_s(forged, seen) > 1.0, (forged, seen)  # ...while the watcher watched
    assert r_set.returncode == 3 and "operator role" in r_set.stderr, r_set.stderr
    assert "you connected as 'monitor'" in r_set.stderr
    assert r_cmd.returncode == 3 and "operator role" in r_cmd.stderr, r_cmd.stderr
    assert r_fri.returncode == 3, r_fri.stderr
    # The monitor role sees every key family of this graph...
    for fam in ("arm", "strategy", "health", "sim"):  # events: see the operator test
        assert seen["families"].get(fam), seen
    assert {"duav/alive/strategy", "duav/alive/fri_bridge", "duav/alive/fri"} <= set(
        seen["alive"]), seen
    # ...the setpoint stream is the strategy's alone, and nothing changed.
    assert seen["setpoint_strategies"].get("forged", 0) == 0, seen
    assert sum(seen["setpoint_strategies"].values()) > 50, seen
    assert get_param(arm, "strategy", "d_prey_m") == before
    assert get_param(arm, "fri_bridge", "request") != "monitor"
    state = monitor(arm.ep, "--user", "monitor", "--echo", "strategy/state", "--count", "1")
    assert "strategy: 'idle'" not in state.stdout, state.stdout


def test_operator_changes_and_commands_but_cannot_forge_setpoints(arm: Arm) -> None:
    watcher = zclient(arm.ep, *creds(arm, "monitor"), "keys", "duav", "8")
    forger = zclient(arm.ep, *creds(arm, "operator"), "put", "duav/arm/setpoint", "5")
    r = monitor(arm.ep, *creds(arm, "operator"), "set", "strategy.d_prey_m", "0.27")
    assert r.returncode == 0 and "ok: strategy.d_prey_m = 0.27" in r.stdout, r.stderr
    forged = result(forger)
    seen = result(watcher)
    assert forged["put"] > 30 and overlap_s(forged, seen) > 1.0, (forged, seen)
    assert seen["setpoint_strategies"].get("forged", 0) == 0, seen
    assert get_param(arm, "strategy", "d_prey_m") == 0.27  # read by the monitor role
    # The monitor role also sees the events family: an accepted change's event.
    ev = zclient(arm.ep, *creds(arm, "monitor"), "--until", "events", "keys", "duav", "60")
    assert ev.stdout is not None and "ready" in ev.stdout.readline()  # it has subscribed
    r = monitor(arm.ep, *creds(arm, "operator"), "set", "strategy.d_prey_m", "0.28")
    assert r.returncode == 0, r.stderr
    assert result(ev)["families"].get("events"), "the monitor role saw no event"
    r = monitor(arm.ep, *creds(arm, "operator"), "command", "disallow", "warp")
    assert r.returncode == 1 and "refused" in r.stdout  # answered by the strategy itself
    r = monitor(arm.ep, *creds(arm, "operator"), "command", "disallow", "catch")
    assert r.returncode == 0 and r.stdout.startswith("ok"), r.stdout + r.stderr
    r = monitor(arm.ep, *creds(arm, "operator"), "command", "allow", "catch")
    assert r.returncode == 0, r.stdout + r.stderr


def test_mutual_tls_with_the_graph_certificates(arm: Arm, tmp_path: Path) -> None:
    tf = tls_files(security_dir())
    ok = monitor(arm.tls_ep, *creds(arm, "operator"), "--ca", str(tf.ca), "--cert",
                 str(tf.cert("operator")), "--key", str(tf.key("operator")), "get", "strategy")
    assert ok.returncode == 0 and "d_prey_m" in ok.stdout, ok.stderr
    # A certificate from another CA is refused, with what to check.
    from duav.security import certs

    ca, ca_key = certs.make_ca("stranger CA")
    cert, key = certs.issue(ca, ca_key, "operator", [], server=False)
    (tmp_path / "c.pem").write_bytes(cert)
    (tmp_path / "k.pem").write_bytes(key)
    bad = monitor(arm.tls_ep, *creds(arm, "operator"), "--ca", str(tf.ca), "--cert",
                  str(tmp_path / "c.pem"), "--key", str(tmp_path / "k.pem"), "get", "strategy")
    assert bad.returncode == 2
    assert "refused the session" in bad.stderr and "client certificate" in bad.stderr
    # A monitor that does not trust the router's certificate (another CA) is refused too.
    (tmp_path / "ca.pem").write_bytes(ca)
    untrusted = monitor(arm.tls_ep, *creds(arm, "operator"), "--ca", str(tmp_path / "ca.pem"),
                        "--cert", str(tf.cert("operator")), "--key", str(tf.key("operator")),
                        "get", "strategy")
    assert untrusted.returncode == 2
    assert "refused the session" in untrusted.stderr and "CA certificate" in untrusted.stderr
    # Over TLS the operator's user needs the operator's certificate: the monitor's
    # certificate with the operator's password gets no operator rights.
    mixed = monitor(arm.tls_ep, *creds(arm, "operator"), "--ca", str(tf.ca), "--cert",
                    str(tf.cert("monitor")), "--key", str(tf.key("monitor")),
                    "--timeout", "2", "set", "strategy.d_prey_m", "0.26")
    assert mixed.returncode in (2, 3), mixed.stdout + mixed.stderr
    assert get_param(arm, "strategy", "d_prey_m") != 0.26
