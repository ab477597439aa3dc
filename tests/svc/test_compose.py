"""docker-compose.yml and Dockerfile: the properties the deployment relies on, checked
on the YAML (no Docker engine needed; `docker compose config` too where the CLI has it).
"""

import os
import re
import shutil
import subprocess

import pytest
import yaml

from tests.svc.conftest import ROOT

COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load(COMPOSE.read_text())


@pytest.fixture(scope="module")
def services(compose):
    return compose["services"]


def _required(text: str, var: str) -> bool:
    """`${VAR:?message}` or `${VAR?message}`: compose refuses to start without VAR."""
    return re.search(r"\$\{" + var + r":?\?[^}]+\}", text) is not None


def _cmd(service) -> list[str]:
    c = service.get("command")
    return c.split() if isinstance(c, str) else list(c or [])


def _env(service) -> dict:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(e.split("=", 1) for e in env)
    return env


def _healthcheck_text(service) -> str:
    test = service["healthcheck"]["test"]
    return " ".join(test) if isinstance(test, list) else test


def test_services(services):
    assert {"redis", "api", "worker"} <= set(services)


def test_redis_is_private_persistent_and_needs_a_password(services, compose):
    r = services["redis"]
    assert r["image"] == "redis:7-alpine"
    assert "ports" not in r, "redis must not be published to the host"
    assert "network_mode" not in r
    cmd = _cmd(r)
    assert cmd[0] == "redis-server"  # the image's entrypoint then drops root
    assert cmd[cmd.index("--appendonly") + 1] == "yes"
    assert _required(cmd[cmd.index("--requirepass") + 1], "REDIS_PASSWORD")
    hc = _healthcheck_text(r)
    assert "redis-cli" in hc and "ping" in hc and "PONG" in hc
    # the healthcheck authenticates: -a/--pass on the line, or REDISCLI_AUTH in the env
    assert "-a " in hc or "--pass" in hc or _required(_env(r).get("REDISCLI_AUTH", ""),
                                                      "REDIS_PASSWORD")
    vols = r.get("volumes") or []
    named = [v.split(":", 1)[0] for v in vols if isinstance(v, str) and v.endswith(":/data")]
    assert named and named[0] in (compose.get("volumes") or {}), "named volume for /data"


def test_api(services):
    a = services["api"]
    assert "build" in a
    cmd = _cmd(a)
    assert cmd[:3] == ["uvicorn", "--factory", "service.app:create_app"]
    assert cmd[cmd.index("--host") + 1] == "0.0.0.0"
    assert cmd[cmd.index("--port") + 1] == "8000"
    env = _env(a)
    assert _required(env["REDIS_URL"], "REDIS_PASSWORD")
    assert re.match(r"^redis://:\$\{REDIS_PASSWORD[^}]*\}@redis:6379/\d+$", env["REDIS_URL"])
    assert _required(env["TRIFOCAL_API_KEYS"], "TRIFOCAL_API_KEYS"), \
        "a non-loopback bind needs API keys"
    assert "8000:8000" in [str(p) for p in a["ports"]]
    hc = _healthcheck_text(a)
    assert "/healthz" in hc and "8000" in hc
    if isinstance(a["healthcheck"]["test"], list) and a["healthcheck"]["test"][:3] == [
            "CMD", "python", "-c"]:
        compile(a["healthcheck"]["test"][3], "healthcheck", "exec")


def test_worker_is_scalable(services):
    w = services["worker"]
    assert _cmd(w) == ["python", "-m", "worker"]
    assert "container_name" not in w and "ports" not in w and "hostname" not in w
    assert w.get("image") == services["api"].get("image")
    assert w.get("build") == services["api"].get("build")
    assert _required(_env(w)["REDIS_URL"], "REDIS_PASSWORD")
    assert _env(w)["REDIS_URL"] == _env(services["api"])["REDIS_URL"]


@pytest.mark.parametrize("name", ["api", "worker"])
def test_waits_for_a_healthy_redis(services, name):
    assert services[name]["depends_on"]["redis"]["condition"] == "service_healthy"


def test_no_secret_has_a_default():
    text = COMPOSE.read_text()
    for var in ("REDIS_PASSWORD", "TRIFOCAL_API_KEYS"):
        uses = re.findall(r"\$\{" + var + r"([^}]*)\}", text)
        assert uses and all(u.startswith((":?", "?")) for u in uses), var


def test_dockerfile():
    text = DOCKERFILE.read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    assert lines[0] == "FROM python:3.11-slim"
    installs = [ln for ln in lines if "pip install" in ln]
    assert installs and not any(re.search(r"\s(-e|--editable)\s", ln) for ln in installs)
    users = [ln.split(None, 1)[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0"), "runs as a non-root user"


def test_factory_reads_the_environment(monkeypatch):
    """`uvicorn --factory service.app:create_app` calls create_app() without arguments:
    it must take REDIS_URL and the API keys from the environment (no Redis contacted)."""
    import uvicorn

    from service.config import get_settings

    url = "redis://:secret@redis:6379/0"
    monkeypatch.setenv("REDIS_URL", url)
    monkeypatch.setenv("TRIFOCAL_API_KEYS", "k1,k2")
    get_settings.cache_clear()
    try:
        config = uvicorn.Config("service.app:create_app", factory=True)
        config.load()
        app = config.loaded_app
        while not hasattr(app, "state") and hasattr(app, "app"):
            app = app.app  # uvicorn's middleware wrappers
        assert app.state.settings.redis_url == url
        assert app.state.settings.keys() == {"k1", "k2"}
        pool = app.state.store.redis.connection_pool.connection_kwargs
        assert pool["host"] == "redis" and pool["password"] == "secret"
    finally:
        get_settings.cache_clear()


def _compose_cli() -> bool:
    if shutil.which("docker") is None:
        return False
    r = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
    return r.returncode == 0


@pytest.mark.skipif(not _compose_cli(), reason="no `docker compose` CLI plugin here")
def test_docker_compose_config_validates():
    env = {**os.environ, "REDIS_PASSWORD": "pw", "TRIFOCAL_API_KEYS": "k"}
    r = subprocess.run(["docker", "compose", "-f", str(COMPOSE), "config", "-q"], env=env,
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    env.pop("REDIS_PASSWORD")
    r = subprocess.run(["docker", "compose", "-f", str(COMPOSE), "config", "-q"], env=env,
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode != 0 and "REDIS_PASSWORD" in r.stderr
