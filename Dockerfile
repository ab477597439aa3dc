# trifocal: the API (uvicorn) and the rq workers share this image; docker-compose.yml
# picks the command. Build: docker build -t trifocal .
# Where no image registry is reachable, build on a base made from Debian's packages
# (./scripts/docker-base, README "Docker"):
#   docker build --build-arg BASE_IMAGE=trifocal-base:bookworm -t trifocal .
# The base needs python3 (3.11 or newer) with venv; the project goes into a virtualenv,
# /opt/venv, so Debian's externally managed system Python (PEP 668) is left alone.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

# Where pip finds packages, when not the default index: unset unless given
# (--build-arg PIP_INDEX_URL=...; pip reads them from the environment). HTTP(S)_PROXY
# and NO_PROXY are Docker's predefined build args.
ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
ARG PIP_TRUSTED_HOST

# The dependencies first, from pyproject.toml alone: a layer that a change of the
# sources leaves cached. Then the project (not editable), only what the package needs,
# copied explicitly.
WORKDIR /src
COPY pyproject.toml ./
RUN python3 -m venv /opt/venv \
    && python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > requirements.txt \
    && pip install -r requirements.txt
COPY README.md ./
COPY solver_core ./solver_core
COPY service ./service
COPY worker ./worker
RUN pip install --no-deps . && rm -rf /src

# Run as an unprivileged user. numba caches compiled kernels per user (the installed
# package directory is not writable by it).
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin trifocal
USER trifocal
WORKDIR /home/trifocal
ENV NUMBA_CACHE_DIR=/home/trifocal/.cache/numba

# Compile the solver's kernels into the image (about a minute): a worker then starts
# without compiling. The cache is only reused on a compatible CPU; elsewhere numba
# recompiles at the first solve. Skip with --build-arg PREWARM=0.
ARG PREWARM=1
RUN if [ "$PREWARM" = "1" ]; then python -c "from worker.main import warm; warm()"; fi

EXPOSE 8000
# docker-compose.yml overrides this for the workers (python -m worker).
CMD ["uvicorn", "--factory", "service.app:create_app", "--host", "0.0.0.0", "--port", "8000"]
