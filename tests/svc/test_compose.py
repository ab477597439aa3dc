"""docker-compose.yml, Dockerfile and Dockerfile.redis: the properties the deployment
relies on, checked on the files (no Docker engine needed; `docker compose config` too
where a compose CLI is installed). The stack itself runs in test_compose_stack.py."""

import os
import re
import shutil
import subprocess

import pytest
import yaml

from tests.svc.conftest import ROOT

COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
DOCKERFILE_REDIS = ROOT / "Dockerfile.redis"
DOCKER_BASE = ROOT / "scripts" / "docker-base"


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load(COMPOSE.read_text())


@pytest.fixture(scope="module")
def services(compose):
    return compose["services"]


def _required(text: str, var: str) -> bool:
    """`${VAR:?message}` or `${VAR?message}`: compose refuses to start without VAR."""
    return re.search(r"\$\{" + var + r":?\?[^}]+\}", text) is not None


def _default(text: str, var: str) -> str | None:
    """The default of `${VAR:-default}` in text (None if VAR is used without one)."""
    m = re.fullmatch(r"(.*)\$\{" + var + r":-([^}]*)\}(.*)", str(text))
    return m and m.group(1) + m.group(2) + m.group(3)


def _dockerfile_lines(path) -> list[str]:
    """The instructions of a Dockerfile, one a line (continuations joined), no comments."""
    lines = [ln.strip() for ln in path.read_text().splitlines()
             if ln.strip() and not ln.lstrip().startswith("#")]
    return re.sub(r"\\\n\s*", " ", "\n".join(lines)).splitlines()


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
    # configurable (no registry: a Redis built from Dockerfile.redis), the official one
    # by default
    assert _default(r["image"], "TRIFOCAL_REDIS_IMAGE") == "redis:7-alpine"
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
    # published on every interface by default (TRIFOCAL_API_PUBLISH=127.0.0.1:P: loopback)
    assert "8000:8000" in [_default(p, "TRIFOCAL_API_PUBLISH") for p in a["ports"]]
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


def test_the_build_takes_its_base_and_pip_index_as_arguments(services):
    """The image's base is a build argument (python:3.11-slim by default, a local Debian
    base where no registry answers); pip's index settings are passed through empty by
    default: no machine's address is written into the file."""
    args = services["api"]["build"]["args"]
    assert services["api"]["build"]["context"] == "."
    assert _default(args["BASE_IMAGE"], "TRIFOCAL_BASE_IMAGE") == "python:3.11-slim"
    declared = {ln.split()[1].split("=")[0] for ln in _dockerfile_lines(DOCKERFILE)
                if ln.startswith("ARG ")}
    assert set(args) <= declared, "every build arg is an ARG of the Dockerfile"
    for name in ("PIP_INDEX_URL", "PIP_EXTRA_INDEX_URL", "PIP_TRUSTED_HOST"):
        assert _default(args[name], name) == "", name
        assert f"ARG {name}" in _dockerfile_lines(DOCKERFILE), "declared without a default"


def test_api_and_workers_share_the_worker_settings(services):
    """/readyz counts a worker live by the heartbeat intervals: the API must read the
    values the workers keep (passed through from the shell, or settings.py's defaults)."""
    api, worker = _env(services["api"]), _env(services["worker"])
    for name in ("TRIFOCAL_WORKER_MONITORING_INTERVAL_S",
                 "TRIFOCAL_WORKER_MAINTENANCE_INTERVAL_S", "TRIFOCAL_RETRIES"):
        assert name in api and name in worker and api[name] == worker[name], name
        assert api[name] is None, f"{name}: passed through, no second default"


def test_no_secret_has_a_default():
    text = COMPOSE.read_text()
    for var in ("REDIS_PASSWORD", "TRIFOCAL_API_KEYS"):
        uses = re.findall(r"\$\{" + var + r"([^}]*)\}", text)
        assert uses and all(u.startswith((":?", "?")) for u in uses), var


def test_dockerfile():
    lines = _dockerfile_lines(DOCKERFILE)
    assert lines[:2] == ["ARG BASE_IMAGE=python:3.11-slim", "FROM ${BASE_IMAGE}"]
    installs = [ln for ln in lines if "pip install" in ln]
    assert installs and not any(re.search(r"\s(-e|--editable)\s", ln) for ln in installs)
    users = [ln.split(None, 1)[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0"), "runs as a non-root user"
    # a virtualenv: Debian's own python3 refuses pip installs into it (PEP 668)
    assert any("-m venv /opt/venv" in ln for ln in lines)
    assert any(ln.startswith("ENV ") and "PATH=/opt/venv/bin:$PATH" in ln for ln in lines)


def test_dockerfile_redis():
    """Redis from Debian's packages on the same base argument, run as the redis user in
    /data (the compose file's volume), taking the compose file's redis-server command."""
    lines = _dockerfile_lines(DOCKERFILE_REDIS)
    assert lines[0].startswith("ARG BASE_IMAGE=") and lines[1] == "FROM ${BASE_IMAGE}"
    assert any("apt-get install" in ln and "redis-server" in ln for ln in lines)
    assert not any(ln.startswith(("COPY", "ADD")) for ln in lines), "builds without a context"
    users = [ln.split(None, 1)[1] for ln in lines if ln.startswith("USER ")]
    assert users == ["redis"]
    assert "WORKDIR /data" in lines
    assert lines[-1] == 'CMD ["redis-server"]'


def test_docker_base_script():
    text = DOCKER_BASE.read_text()
    assert os.access(DOCKER_BASE, os.X_OK)
    assert subprocess.run(["bash", "-n", str(DOCKER_BASE)]).returncode == 0
    assert "debootstrap" in text and "docker import" in text
    assert "trifocal-base:bookworm" in text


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


def compose_cli() -> list[str] | None:
    """The compose command here: the `docker compose` plugin (v2), else Debian's
    docker-compose (v1, bookworm's package); None without either."""
    if shutil.which("docker") is not None:
        r = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
        if r.returncode == 0:
            return ["docker", "compose"]
    if shutil.which("docker-compose") is not None:
        r = subprocess.run(["docker-compose", "version"], capture_output=True, text=True)
        if r.returncode == 0:
            return ["docker-compose"]
    return None


@pytest.mark.skipif(compose_cli() is None,
                    reason="no compose CLI here (`docker compose` plugin or docker-compose)")
def test_docker_compose_config_validates():
    cli = compose_cli()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TRIFOCAL_", "PIP_"))}
    env |= {"REDIS_PASSWORD": "pw", "TRIFOCAL_API_KEYS": "k"}
    r = subprocess.run([*cli, "-f", str(COMPOSE), "config"], env=env,
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    resolved = yaml.safe_load(r.stdout)["services"]
    assert resolved["redis"]["image"] == "redis:7-alpine"
    assert resolved["api"]["build"]["args"]["BASE_IMAGE"] == "python:3.11-slim"
    env |= {"TRIFOCAL_REDIS_IMAGE": "trifocal-redis:bookworm",
            "TRIFOCAL_BASE_IMAGE": "trifocal-base:bookworm",
            "TRIFOCAL_WORKER_MAINTENANCE_INTERVAL_S": "2"}
    r = subprocess.run([*cli, "-f", str(COMPOSE), "config"], env=env,
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    resolved = yaml.safe_load(r.stdout)["services"]
    assert resolved["redis"]["image"] == "trifocal-redis:bookworm"
    assert resolved["worker"]["build"]["args"]["BASE_IMAGE"] == "trifocal-base:bookworm"
    for name in ("api", "worker"):
        assert str(_env(resolved[name])["TRIFOCAL_WORKER_MAINTENANCE_INTERVAL_S"]) == "2"
    env.pop("REDIS_PASSWORD")
    r = subprocess.run([*cli, "-f", str(COMPOSE), "config", "-q"], env=env,
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode != 0 and "REDIS_PASSWORD" in r.stderr
