# trifocal: the API (uvicorn) and the rq workers share this image; docker-compose.yml
# picks the command. Build: docker build -t trifocal .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# Install the project (not editable): only what the package needs, copied explicitly.
WORKDIR /src
COPY pyproject.toml README.md ./
COPY solver_core ./solver_core
COPY service ./service
COPY worker ./worker
RUN pip install . && rm -rf /src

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
