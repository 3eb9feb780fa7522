#!/bin/bash
# Builds the committed Dockerfile with podman (in Docker format, which keeps HEALTHCHECK) against
# the locally made bases (make_bases.sh) and tests the container from outside: it runs as a non-root user on a read-only root filesystem,
# becomes ready, its HEALTHCHECK passes, POST /ground answers what the host's own `zsg ground`
# answers on the same frame, and on SIGTERM the requests in flight (uploads still arriving)
# finish with 200 before it exits 0. Prints the image size and the time from `podman run` to
# ready. Needs podman, runc and debootstrap (Debian), the host's release binary
# (target/release/zsg, for frames and the reference answer) and ONNX Runtime (`make ort`).
#
# Usage: tools/container/test.sh      (ZSG_CONTAINER_PORT, default 18090)
set -euo pipefail
cd "$(dirname "$0")/../.."

P=(podman --runtime runc)
# This machine refuses podman's default ulimits; these are accepted.
LIMITS=(--ulimit nofile=1024:1024 --ulimit nproc=1024:1024)
PORT=${ZSG_CONTAINER_PORT:-18090}
IMAGE=localhost/zsg-serve:test
ZSG=target/release/zsg
RUST_VERSION=$(rustc --version | cut -d' ' -f2)
TMP=$(mktemp -d)
cid=""
cleanup() { [ -n "$cid" ] && "${P[@]}" rm -f "$cid" > /dev/null 2>&1; rm -rf "$TMP"; }
trap cleanup EXIT
since() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }
fail() { echo "FAIL: $*"; [ -n "$cid" ] && "${P[@]}" logs "$cid" 2>&1 | tail -20; exit 1; }

tools/container/make_bases.sh > /dev/null

echo "== podman build (Dockerfile, bases made locally)"
t0=$(date +%s)
"${P[@]}" build --format docker --network host "${LIMITS[@]}" \
    --build-arg RUST_IMAGE=localhost/zsg-base/rust:"$RUST_VERSION" \
    --build-arg RUNTIME_IMAGE=localhost/zsg-base/debian:bookworm-slim \
    -t "$IMAGE" . > "$TMP/build.log" 2>&1 || { tail -30 "$TMP/build.log"; fail "podman build"; }
echo "built in $(( $(date +%s) - t0 )) s; image size $("${P[@]}" image inspect "$IMAGE" --format '{{.Size}}' | awk '{printf "%.0f MB", $1 / 1e6}')"

echo "== run: read-only root, no volume, published on 127.0.0.1:$PORT"
start=$(date +%s.%N)
cid=$("${P[@]}" run -d --read-only "${LIMITS[@]}" --network host -e ZSG_PORT="$PORT" -e ZSG_LOG=info "$IMAGE")
for _ in $(seq 1 600); do
    curl -fsS "http://127.0.0.1:$PORT/readyz" > /dev/null 2>&1 && break
    [ "$("${P[@]}" inspect "$cid" --format '{{.State.Running}}')" = true ] || fail "the container exited"
    sleep 0.05
done
curl -fsS "http://127.0.0.1:$PORT/readyz" > /dev/null || fail "never ready"
echo "ready $(since "$start") s after podman run"

uid=$("${P[@]}" exec "$cid" id -u)
[ "$uid" != 0 ] || fail "runs as root"
echo "runs as uid $uid ($("${P[@]}" exec "$cid" id -un))"
"${P[@]}" exec --user 0 "$cid" touch /usr/local/bin/x 2> /dev/null && fail "the root filesystem is writable (even for root)"
"${P[@]}" exec "$cid" touch /var/lib/zsg/x 2> /dev/null && fail "/var/lib/zsg is writable without a volume"
echo "root filesystem read-only"
"${P[@]}" healthcheck run "$cid" || fail "HEALTHCHECK"
echo "HEALTHCHECK passes ($("${P[@]}" image inspect "$IMAGE" --format '{{json .HealthCheck.Test}}'))"

"$ZSG" synth --out "$TMP/scenes" --scenes 2 --seed 5 > /dev/null
read -r img dep q < <(python3 -c "import json,sys; s=json.loads(open('$TMP/scenes/samples.jsonl').readline()); print(s['image'], s['depth'], s['query'])")
got=$(curl -fsS -F "image=@$TMP/scenes/$img" -F "depth=@$TMP/scenes/$dep" -F "query=$q" "http://127.0.0.1:$PORT/ground") || fail "POST /ground"
want=$("$ZSG" ground --image "$TMP/scenes/$img" --depth "$TMP/scenes/$dep" --query "$q")
python3 - "$got" "$want" <<'EOF' || fail "the container's answer differs from the host's"
import json, sys
got, want = (json.loads(a) for a in sys.argv[1:3])
keys = ("x1", "y1", "x2", "y2", "score")
assert len(got["boxes"]) == len(want["boxes"]) and all(abs(g[k] - w[k]) < 1e-3 for g, w in zip(got["boxes"], want["boxes"]) for k in keys), (got["boxes"], want["boxes"])
assert got["model"] == want["model"], (got["model"], want["model"])
print(f"POST /ground {got['query']!r}: {len(got['boxes'])} box(es), the host's answer, model {got['model']}")
EOF

echo "== SIGTERM with 6 requests in flight (each upload throttled to take about 3 s)"
python3 -c "
import zlib, struct, os
w, h = 1280, 960
raw = b''.join(b'\x00' + os.urandom(w * 3) for _ in range(h))
def chunk(t, d): return struct.pack('>I', len(d)) + t + d + struct.pack('>I', zlib.crc32(t + d))
open('$TMP/big.png', 'wb').write(b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', w, h, 8, 2, 0, 0, 0)) + chunk(b'IDAT', zlib.compress(raw, 1)) + chunk(b'IEND', b''))
"
rate=$(( $(stat -c %s "$TMP/big.png") / 3 ))
for i in 1 2 3 4 5 6; do
    curl -sS -o "$TMP/r$i.json" -w '%{http_code}' --limit-rate "$rate" -F "image=@$TMP/big.png" -F "query=the mug" "http://127.0.0.1:$PORT/ground" > "$TMP/code$i" 2> "$TMP/err$i" &
done
sleep 1
t_term=$(date +%s.%N)
"${P[@]}" kill --signal TERM "$cid" > /dev/null
wait
codes=$(for f in "$TMP"/code?; do printf '%s ' "$(cat "$f")"; done)
exit_code=$("${P[@]}" wait "$cid")
echo "answers: $codes; the container exited $exit_code, $(since "$t_term") s after SIGTERM"
[ "$codes" = "200 200 200 200 200 200 " ] || fail "a request in flight was lost: $codes $(cat "$TMP"/err?)"
[ "$exit_code" = 0 ] || fail "exit code $exit_code"
"${P[@]}" logs "$cid" 2>&1 | grep -qi "shut" || echo "(no shutdown line in the log)"
echo "PASS: the container passes its outside tests"
