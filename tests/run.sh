#!/usr/bin/env bash
# The whole test suite, from a fresh machine: installs what the tests need, builds every
# binary once into the repository's ./target (cargo's default, the folder the README's demo
# command builds into too; $CARGO_TARGET_DIR overrides it for both), then runs every test.
# README.md's test command and .ci/run both call this script.
set -euo pipefail
cd "$(dirname "$0")/.."

export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"

# System packages: a TrueType font for plots (fonts-dejavu-core), openssl, python3-venv.
need_apt=()
[ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ] || need_apt+=(fonts-dejavu-core)
# openssl, for the test certificates of the security tests (config/zenoh/make-certs.sh).
command -v openssl >/dev/null 2>&1 || need_apt+=(openssl)
# iproute2, for the two-ward test's network namespaces (tests/router_mesh.rs).
command -v ip >/dev/null 2>&1 || need_apt+=(iproute2)
# Python with venv and pip, for the test tools below.
command -v python3 >/dev/null 2>&1 || need_apt+=(python3)
python3 -c "import venv, ensurepip" >/dev/null 2>&1 || need_apt+=(python3-venv)
# The console's browser tests: Debian's Chromium (headless) and Node for its driver.
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
command -v node >/dev/null 2>&1 || need_apt+=(nodejs)
command -v npm >/dev/null 2>&1 || need_apt+=(npm)
if [ ${#need_apt[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "installing: ${need_apt[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}"
  else
    echo "warning: missing ${need_apt[*]} and cannot apt-get install; tests that need them will fail" >&2
  fi
fi

# Python: Rerun's SDK of the same release as the Rust one, to read recordings back, and the
# Zenoh Python client of the same release as the Rust one, for the client example of docs/protocol.md.
VENV="${BWS_VENV:-$HOME/.cache/bws/venv}"
PY_PKGS=("rerun-sdk[datafusion]==0.36.3" "eclipse-zenoh==1.10.2")
if ! "$VENV/bin/python" - >/dev/null 2>&1 <<'PY'
import sys
from importlib.metadata import version
sys.exit(0 if version("rerun-sdk") == "0.36.3" and version("eclipse-zenoh") == "1.10.2" else 1)
PY
then
  echo "installing ${PY_PKGS[*]} into $VENV"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q --upgrade pip
  "$VENV/bin/pip" install -q "${PY_PKGS[@]}"
fi
export BWS_PYTHON="$VENV/bin/python"

# The browser driver's one package (playwright-core, pinned in tests/browser/package-lock.json;
# it drives /usr/bin/chromium and downloads no browser).
if ! grep -qs '"version": "1.57.0"' tests/browser/node_modules/playwright-core/package.json; then
  echo "installing tests/browser's playwright-core"
  (cd tests/browser && npm ci --no-audit --no-fund --loglevel=error)
fi

echo "== build (target: $CARGO_TARGET_DIR)"
cargo build --workspace --bins --locked
# The multi-process tests run the release binaries, the ones `bws demo` runs (README): debug
# builds of Zenoh and of the loop cost several times the CPU, and on this two-core machine,
# whose host at times takes half of it back (steal), the debug-built services overran their
# periods (p99 7 ms, a pretension that never settled) where the release ones keep time.
cargo build --release --workspace --bins --locked
echo "== format check"
cargo fmt --all -- --check
echo "== lints"
if cargo clippy --version >/dev/null 2>&1; then
  cargo clippy --workspace --all-targets --locked -- -D warnings
else
  # The toolchain ships clippy as a rustup component; it cannot be fetched here if missing.
  echo "warning: cargo clippy is not installed: lints not checked" >&2
fi
echo "== the control loop without the simulated world (real hardware only, feature \`sim\` off)"
cargo check -p bws-control-loop --no-default-features --locked
echo "== benchmarks compile"
cargo bench --workspace --locked --no-run
echo "== tests"
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
set +e
status=0
# Every test binary runs even after a failure, so the summary counts all of them. Unit and
# doc tests in the debug build (debug assertions on), the multi-process tests of tests/ in
# release, one at a time: each starts three to five services, and two at once on two cores
# delayed readings and heartbeats by tens of ms.
for run in "--lib --bins" "--doc"; do
  # shellcheck disable=SC2086
  cargo test --workspace --locked --no-fail-fast ${run} 2>&1 | tee -a "$log"
  r=${PIPESTATUS[0]}
  [ "$r" = 0 ] || status=$r
done
sys_log="$(mktemp)"
trap 'rm -f "$log" "$sys_log"' EXIT
# Services of this build left running by a test binary that was itself killed (orphans, parent
# pid 1) would load the machine under every later test: named and killed, before and after.
reap() {
  local pid exe
  for pid in $(ps -e -o pid=,ppid= | awk '$2 == 1 { print $1 }'); do
    exe=$(readlink "/proc/$pid/exe" 2>/dev/null) || continue
    case "$exe" in
      "$CARGO_TARGET_DIR"/*)
        echo "warning: killing a leftover process of this build: $pid $exe" >&2
        kill -KILL "$pid" 2>/dev/null || true
        ;;
    esac
  done
}
reap
cargo test --workspace --locked --no-fail-fast --release --test '*' -- --test-threads=1 2>&1 \
  | tee "$sys_log"
sys_status=${PIPESTATUS[0]}
cat "$sys_log" >>"$log"
retried=()
if [ "$sys_status" != 0 ]; then
  # A multi-process test that failed is run once more, alone. This VM's host at times takes
  # back half of its CPU (steal) and freezes it for hundreds of ms, which faults a real-time
  # loop honestly; a test that fails again is a failure. Both results are printed, and
  # "retried:" names every test that needed it.
  mapfile -t failed < <(awk '/^     Running / { bin = $2; sub(/\.rs$/, "", bin) }
                             /^test .* \.\.\. FAILED$/ { print bin " " $2 }' "$sys_log")
  sys_status=0
  [ ${#failed[@]} -gt 0 ] || sys_status=1
  for entry in "${failed[@]}"; do
    bin=${entry%% *}
    name=${entry#* }
    echo "== retry: $bin::$name (failed once)"
    cargo test --workspace --locked --release --test "$bin" -- --exact "$name" \
      --test-threads=1 2>&1 | tee -a "$log.retry"
    if [ "${PIPESTATUS[0]}" = 0 ]; then
      retried+=("$bin::$name")
    else
      sys_status=1
    fi
  done
  rm -f "$log.retry"
fi
[ "$sys_status" = 0 ] || status=$sys_status
reap
set -e
passed=$(awk '/^test result:/ { for (i = 1; i <= NF; i++) if ($(i+1) ~ /^passed/) s += $i } END { print s + 0 }' "$log")
failed_n=$(awk '/^test result:/ { for (i = 1; i <= NF; i++) if ($(i+1) ~ /^failed/) s += $i } END { print s + 0 }' "$log")
if [ ${#retried[@]} -gt 0 ]; then
  echo "summary: ${passed} passed, ${failed_n} failed (${#retried[@]} of them passed when run again alone)"
  echo "retried: ${retried[*]}"
else
  echo "summary: ${passed} passed, ${failed_n} failed"
fi
exit "$status"
