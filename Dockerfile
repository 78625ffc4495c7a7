# The image of every Discern service in docker-compose.yml: `discern serve` (api), `discern worker`, migrations.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=egl
# libgomp: torch and scikit-learn; libegl/libgl: MuJoCo, when frames are rendered from states.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 libegl1 libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
# torch's CPU build first: a bare `torch` requirement would fetch a multi-GB CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY server server
COPY worker worker
COPY migrations migrations
RUN pip install .
# The browser UI: static files, read from here rather than from the installed package.
COPY web web
ENV DISCERN_WEB_DIR=/app/web

RUN useradd --create-home --uid 1000 discern && mkdir /data && chown discern /data
USER discern
ENV DISCERN_DATA_DIR=/data
EXPOSE 8000
CMD ["discern", "serve", "--host", "0.0.0.0"]
