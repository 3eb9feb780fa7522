# zsg-serve in a container: `docker build -t zsg-serve .` then
# `docker run --rm -p 8080:8080 zsg-serve` (or `docker compose up`). README: "Run with Docker".
#
# Where images cannot be pulled, tools/container/make_bases.sh makes both bases from Debian
# packages and tools/container/test.sh builds this file against them:
#   --build-arg RUST_IMAGE=localhost/zsg-base/rust:1.95.0 --build-arg RUNTIME_IMAGE=localhost/zsg-base/debian:bookworm-slim
ARG RUST_IMAGE=docker.io/library/rust:1.95.0-slim-bookworm
ARG RUNTIME_IMAGE=docker.io/library/debian:bookworm-slim

# ---- build: the binary (three.js from npm is embedded in it), and ONNX Runtime from its wheel
FROM ${RUST_IMAGE} AS build
RUN command -v npm >/dev/null && command -v pip3 >/dev/null && command -v unzip >/dev/null \
    || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends nodejs npm python3-pip unzip \
        && rm -rf /var/lib/apt/lists/*)
WORKDIR /src
COPY package.json package-lock.json ./
RUN npm ci --no-audit --no-fund
# The pinned wheel, as `make ort` takes it: only its shared library is kept.
RUN pip3 download --no-deps --only-binary=:all: --dest /tmp/wheel --python-version 3.11 --platform manylinux_2_28_x86_64 onnxruntime==1.32.0 \
    && unzip -j /tmp/wheel/onnxruntime-*.whl 'onnxruntime/capi/libonnxruntime.so.1.32.0' -d /opt/ort
COPY Cargo.toml Cargo.lock build.rs ./
COPY src src
COPY migrations migrations
COPY static static
COPY benches benches
RUN cargo build --release --locked --bin zsg && strip target/release/zsg

# ---- run: the binary, the library, the default model; nothing else
FROM ${RUNTIME_IMAGE}
LABEL org.opencontainers.image.title="zsg-serve" \
      org.opencontainers.image.description="Point at an object with words: zero-shot visual grounding (ZSGNet) behind an HTTP/WebSocket server" \
      org.opencontainers.image.licenses="MIT" \
      org.opencontainers.image.source="https://github.com/zsg-serve/zsg-serve"
RUN groupadd --system --gid 10001 zsg && useradd --system --uid 10001 --gid zsg --home-dir /var/lib/zsg --no-create-home --shell /usr/sbin/nologin zsg \
    && mkdir -p /var/lib/zsg && chown zsg:zsg /var/lib/zsg
COPY --from=build /src/target/release/zsg /usr/local/bin/zsg
COPY --from=build /opt/ort/libonnxruntime.so.1.32.0 /usr/local/lib/zsg/libonnxruntime.so.1.32.0
COPY models/zsg-lite-synth/manifest.json models/zsg-lite-synth/model.onnx models/zsg-lite-synth/vectors.i8 models/zsg-lite-synth/vocab.txt models/zsg-lite-synth/README.md \
     models/zsg-lite-synth/detector.onnx models/zsg-lite-synth/lexicon.json models/zsg-lite-synth/gate.json \
     models/zsg-lite-synth/trunk.onnx models/zsg-lite-synth/bank.json models/zsg-lite-synth/classifier.onnx /usr/share/zsg/models/zsg-lite-synth/
# The root filesystem may be read-only: the server writes only under /var/lib/zsg (captured
# samples; mount a volume there to keep them), and only when asked to. The image serves: it
# holds no training environment, so POST /finetune answers how to fine-tune outside it.
ENV ZSG_HOST=0.0.0.0 \
    ZSG_PORT=8080 \
    ZSG_MODEL=/usr/share/zsg/models/zsg-lite-synth \
    ZSG_ORT_LIB=/usr/local/lib/zsg/libonnxruntime.so.1.32.0 \
    ZSG_CAPTURE_DIR=/var/lib/zsg/captures \
    ZSG_FINETUNE_DIR=/var/lib/zsg/finetune \
    ZSG_SERVING_IMAGE=true \
    HOME=/var/lib/zsg
USER 10001:10001
WORKDIR /var/lib/zsg
EXPOSE 8080
HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=3 CMD ["/usr/local/bin/zsg", "probe"]
# Exec form: the server is PID 1 and gets SIGTERM itself (it drains, then exits).
ENTRYPOINT ["/usr/local/bin/zsg"]
CMD ["serve"]
