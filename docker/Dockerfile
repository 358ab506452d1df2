# cosim, headless. Build from the repository root:
#   docker build -f docker/Dockerfile -t cosim .
#   docker run --rm -v "$PWD/out:/out" cosim                  # cosim run on the default scenario
#   docker run --rm -v "$PWD/out:/out" cosim run --scenario city-3 --seed 7
# Runs write their MCAP logs under /out/runs/ (the mounted folder); open them in Foxglove on the host.
FROM python:3.11-slim

# libsumo links against X11/GL client libraries even when run headless
RUN apt-get update \
 && apt-get install -y --no-install-recommends libx11-6 libxext6 libxrender1 libgl1 \
 && rm -rf /var/lib/apt/lists/*

ENV PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    COSIM_SCENARIOS=/opt/cosim/sumo_scenarios

WORKDIR /opt/cosim
COPY pyproject.toml README.md ./
COPY cosim ./cosim
COPY sumo_scenarios ./sumo_scenarios
COPY opencellid_data ./opencellid_data
COPY checkpoints ./checkpoints
# the CPU build of torch: the default index would pull a multi-GB CUDA build
RUN pip install --extra-index-url https://download.pytorch.org/whl/cpu -e .

RUN useradd --create-home cosim && mkdir -p /out && chown cosim /out
USER cosim
WORKDIR /out
VOLUME /out
ENTRYPOINT ["cosim"]
CMD ["run"]
