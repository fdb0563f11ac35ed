# baker in a container: installs exactly as the README does (pip install .).
#   docker build -t baker .
#   docker run --rm -v "$PWD:/work" -w /work baker run configs/spot.yaml
FROM python:3.11-slim
WORKDIR /opt/baker
COPY pyproject.toml README.md ./
COPY baker ./baker
RUN pip install --no-cache-dir .
WORKDIR /work
ENTRYPOINT ["baker"]
