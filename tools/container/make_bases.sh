#!/bin/bash
# Makes, from Debian packages alone, the two base images the Dockerfile names, for machines that
# cannot pull images (the Dockerfile's defaults are docker.io/library/rust and debian:bookworm-slim):
#
#   localhost/zsg-base/debian:bookworm-slim   debootstrap --variant=minbase bookworm
#   localhost/zsg-base/rust:VERSION           that, plus the build tools and the host's own Rust
#                                             toolchain (the same version as `rustc --version` here)
#
# Usage: tools/container/make_bases.sh   (root, or podman rootless with debootstrap via sudo)
# Rebuilds an image only when it is missing; ZSG_REBUILD_BASES=1 rebuilds both.
set -euo pipefail

PODMAN=(podman --runtime runc)
MIRROR=${ZSG_DEBIAN_MIRROR:-http://deb.debian.org/debian}
WORK=${ZSG_BASES_WORK:-/var/tmp/zsg-bases}
RUST_VERSION=$(rustc --version | cut -d' ' -f2)
RUNTIME=localhost/zsg-base/debian:bookworm-slim
BUILDER=localhost/zsg-base/rust:$RUST_VERSION

have() { [ -z "${ZSG_REBUILD_BASES:-}" ] && "${PODMAN[@]}" image exists "$1"; }

mkdir -p "$WORK"
if ! have "$RUNTIME"; then
    echo "== $RUNTIME: debootstrap --variant=minbase bookworm from $MIRROR"
    rm -rf "$WORK/rootfs"
    debootstrap --variant=minbase --include=ca-certificates bookworm "$WORK/rootfs" "$MIRROR" > "$WORK/debootstrap.log"
    # As the official slim image: no apt lists, docs or man pages.
    r="$WORK/rootfs"
    rm -rf "$r"/var/lib/apt/lists/* "$r"/var/cache/apt/*.bin "$r"/var/cache/apt/archives/*.deb "$r"/usr/share/doc/* "$r"/usr/share/man/* \
        "$r"/usr/share/info/* "$r"/usr/share/locale/* "$r"/var/log/*.log "$r"/var/log/apt/*
    tar -C "$WORK/rootfs" -c . | "${PODMAN[@]}" import --change 'CMD ["/bin/bash"]' - "$RUNTIME"
    rm -rf "$WORK/rootfs"
fi

if ! have "$BUILDER"; then
    echo "== $BUILDER: $RUNTIME + build tools + the host's Rust $RUST_VERSION"
    ctx="$WORK/builder-context"
    rm -rf "$ctx" && mkdir -p "$ctx/rust"
    sysroot=$(rustc --print sysroot)
    # The toolchain without its documentation (what rustup's minimal profile holds).
    for d in bin lib libexec etc; do [ -e "$sysroot/$d" ] && cp -a "$sysroot/$d" "$ctx/rust/"; done
    # Certificate authorities this host added itself (e.g. a TLS-inspecting proxy in front of the
    # package registries): the builder reaches crates.io, npm and PyPI the way the host does.
    mkdir -p "$ctx/ca"
    cp /usr/local/share/ca-certificates/*.crt "$ctx/ca/" 2> /dev/null || true
    cat > "$ctx/Containerfile" <<EOF
FROM $RUNTIME
RUN apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \\
        gcc libc6-dev make pkg-config git curl nodejs npm python3 python3-pip unzip \\
    && rm -rf /var/lib/apt/lists/*
COPY ca /usr/local/share/ca-certificates
RUN update-ca-certificates
COPY rust /usr/local/rust
ENV PATH=/usr/local/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin CARGO_HOME=/usr/local/cargo
RUN rustc --version && cargo --version
EOF
    "${PODMAN[@]}" build --network host --ulimit nofile=1024:1024 --ulimit nproc=1024:1024 -t "$BUILDER" "$ctx"
    rm -rf "$ctx"
fi
"${PODMAN[@]}" images --filter reference='localhost/zsg-base/*'
