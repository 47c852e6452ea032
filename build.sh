#!/usr/bin/env bash
# Lunar Lab build driver. Every step is idempotent: a second run checks what is in place and says so.
#
#   ./build.sh setup          make this machine able to build for wasm32 (toolchain, wasm-bindgen, wasm-pack)
#   ./build.sh build [--dev]  the wasm module for the page, into www/pkg (release unless --dev)
#   ./build.sh serve [PORT]   setup + build, then serve www/ on http://127.0.0.1:PORT (default 8080)
#   ./build.sh test           setup, then wasm-pack test --node, cargo test, and the browser tests
#   ./build.sh bench [--peers] [--learning-time]  performance figures (--peers: also Gymnasium, in a venv;
#                             --learning-time: PPO and Double DQN trained to a mean >= 200, native and wasm)
#   ./build.sh bench --learning [--only ROWS]  the learning benchmark: every agent over seeds 1..5
#                             (about an hour on 2 cores), then its table and figures (docs/learning-benchmark.md)
#   ./build.sh pretrain [--only ppo,ddqn,bc,gail,gcsl,ppo_continuous]  train, evaluate and write pretrained/*.safetensors
#                             and pretrained/README.md (native release build; tens of minutes for all)
#   ./build.sh pretrain --check [--only ...]  retrain in memory and say, file by file, whether the
#                             committed weights are reproduced bit for bit
#   ./build.sh fuzz [SECONDS] [TARGET...]  cargo-fuzz targets (checkpoint demos config step sb3), SECONDS
#                             each (default 600), one after the other; nightly if rustup has it, else
#                             the stable toolchain with RUSTC_BOOTSTRAP=1 (LUNAR_FUZZ_TOOLCHAIN=stable forces that)
#   ./build.sh soak           10M random env steps natively + 1M in wasm (Node), and DQN memory
#
# Tools the project installs itself live in $LUNAR_TOOLS (default ~/.cache/lunar-lab), so that a
# fresh clone of the repository reuses them instead of compiling them again.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
TOOLS="${LUNAR_TOOLS:-$HOME/.cache/lunar-lab}"
LOGS="$TOOLS/logs"
WASM_TARGET=wasm32-unknown-unknown
mkdir -p "$TOOLS/bin" "$LOGS"
export PATH="$TOOLS/bin:$PATH"

say() { printf '==> %s\n' "$*"; }
skip() { printf '    %s (already done)\n' "$*"; }
die() { printf '\nbuild.sh: %s\n' "$*" >&2; exit 1; }

# Runs a long command with its output in a log; on failure shows the end of the log and names the step.
logged() {
    local step="$1"; shift
    local log="$LOGS/$step.log"
    local started=$SECONDS
    if ! "$@" >"$log" 2>&1; then
        tail -n 25 "$log" >&2
        die "step '$step' failed (full log: $log)"
    fi
    printf '    %s took %ds\n' "$step" $((SECONDS - started))
}

wasm_bindgen_version() {
    # The CLI must match the library exactly, so read the version Cargo.lock pinned.
    awk '/^name = "wasm-bindgen"$/ { getline; gsub(/version = |"/, ""); print; exit }' "$ROOT/Cargo.lock"
}

# --- toolchain -----------------------------------------------------------------------------------

# Debian's rustc-web ships without a wasm32 std; we build it once from the matching std source.
DEBIAN_RUSTLIB=/usr/lib/rustlib
have_rustup_wasm() {
    command -v rustup >/dev/null 2>&1 && rustup target list --installed 2>/dev/null | grep -qx "$WASM_TARGET"
}

setup_toolchain() {
    # LUNAR_TOOLCHAIN=debian forces the offline route (to test it on a machine where rustup works).
    if [ "${LUNAR_TOOLCHAIN:-auto}" = debian ]; then
        setup_debian_toolchain
        return
    fi
    if have_rustup_wasm; then
        skip "rustup has the $WASM_TARGET target"
        return
    fi
    if command -v rustup >/dev/null 2>&1 && [ ! -e "$TOOLS/rustup-offline" ]; then
        say "rustup target add $WASM_TARGET"
        if timeout 120 rustup target add "$WASM_TARGET" >"$LOGS/rustup-target.log" 2>&1; then
            return
        fi
        # Remember that the rustup route is closed here, so later runs go straight to Debian's.
        touch "$TOOLS/rustup-offline"
        say "rustup cannot download the target here; using Debian's rustc-web toolchain instead"
    fi
    setup_debian_toolchain
}

setup_debian_toolchain() {
    local pkgs="rustc-web cargo-web rust-web-src lld-22"
    # shellcheck disable=SC2086
    if dpkg -s $pkgs >/dev/null 2>&1; then
        skip "Debian packages $pkgs"
    else
        say "apt-get install $pkgs"
        command -v apt-get >/dev/null 2>&1 || die "step 'apt-install' failed: no rustup wasm32 target and no apt-get"
        logged apt-update apt-get update
        # shellcheck disable=SC2086
        logged apt-install env DEBIAN_FRONTEND=noninteractive apt-get install -y $pkgs
    fi
    use_debian_toolchain
    local version stamp
    version="$(/usr/bin/rustc --version)"
    stamp="$DEBIAN_RUSTLIB/$WASM_TARGET/lib/.lunar-std-built"
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$version" ]; then
        skip "wasm32 std for $version"
        return
    fi
    say "building the wasm32 std from /usr/lib/rustlib/src/rust (once)"
    local scratch="$TOOLS/std-build"
    rm -rf "$scratch"
    mkdir -p "$scratch/src"
    printf '[package]\nname = "lunar_std_seed"\nversion = "0.0.0"\nedition = "2021"\n[lib]\npath = "src/lib.rs"\n' >"$scratch/Cargo.toml"
    : >"$scratch/src/lib.rs"
    # `test` must be in the list: wasm-bindgen-test's harness links against it.
    logged wasm-std env -C "$scratch" RUSTC_BOOTSTRAP=1 RUSTFLAGS=-Zforce-unstable-if-unmarked \
        CARGO_TARGET_DIR="$scratch/target" \
        cargo build --release --target "$WASM_TARGET" -Zbuild-std=std,panic_abort,panic_unwind,test
    mkdir -p "$DEBIAN_RUSTLIB/$WASM_TARGET/lib"
    find "$scratch/target/$WASM_TARGET/release/deps" -name '*.rlib' ! -name 'liblunar_std_seed*' \
        -exec cp {} "$DEBIAN_RUSTLIB/$WASM_TARGET/lib/" \;
    printf '%s' "$version" >"$stamp"
    rm -rf "$scratch"
}

use_debian_toolchain() {
    # Debian's compiler must win over rustup's shims, and our tools over both.
    export PATH="$TOOLS/bin:/usr/bin:$PATH"
}

select_toolchain() {
    if { [ "${LUNAR_TOOLCHAIN:-auto}" = debian ] || ! have_rustup_wasm; } && [ -f "$DEBIAN_RUSTLIB/$WASM_TARGET/lib/.lunar-std-built" ]; then
        use_debian_toolchain
    fi
}

setup_tools() {
    local wbg
    wbg="$(wasm_bindgen_version)"
    [ -n "$wbg" ] || die "step 'wasm-bindgen-cli' failed: no wasm-bindgen version in Cargo.lock"
    if command -v wasm-bindgen >/dev/null 2>&1 && [ "$(wasm-bindgen --version)" = "wasm-bindgen $wbg" ]; then
        skip "wasm-bindgen-cli $wbg"
    else
        say "cargo install wasm-bindgen-cli $wbg (about 10 minutes, once)"
        logged wasm-bindgen-cli cargo install --root "$TOOLS" wasm-bindgen-cli --version "$wbg"
    fi
    if command -v wasm-pack >/dev/null 2>&1; then
        skip "$(wasm-pack --version)"
    else
        say "cargo install wasm-pack (about 10 minutes, once)"
        logged wasm-pack cargo install --root "$TOOLS" wasm-pack --version 0.15.1
    fi
}

setup_browser() {
    if [ -x /usr/bin/chromium ]; then
        skip "chromium"
    else
        say "apt-get install chromium"
        logged apt-update-browser apt-get update
        logged apt-chromium env DEBIAN_FRONTEND=noninteractive apt-get install -y chromium
    fi
    if [ -d "$ROOT/tests/e2e/node_modules/playwright-core" ]; then
        skip "playwright-core"
    else
        say "npm ci (playwright-core)"
        logged npm-e2e npm --prefix "$ROOT/tests/e2e" ci --no-audit --no-fund
    fi
}

cmd_setup() {
    local started=$SECONDS
    say "setup"
    setup_toolchain
    select_toolchain
    setup_tools
    printf '    setup finished in %ds\n' $((SECONDS - started))
}

# --- build, serve, test --------------------------------------------------------------------------

cmd_build() {
    # The browser tests build with --dev: it reuses the dependencies `wasm-pack test` just compiled
    # (they are at opt-level 3 in the dev profile too), which saves a full release build in CI.
    local profile="${1:---release}"
    say "wasm-pack build --target web $profile -> www/pkg"
    logged wasm-pack-build wasm-pack build "$ROOT" --target web "$profile" --out-dir www/pkg --no-typescript
    # The page fetches weights from its own origin, so the served tree carries a copy of pretrained/.
    rm -rf "$ROOT/www/pretrained"
    mkdir -p "$ROOT/www/pretrained"
    cp "$ROOT/pretrained/"* "$ROOT/www/pretrained/" 2>/dev/null || true
    ls -l "$ROOT/www/pkg/"*.wasm | awk '{ printf "    %s: %d KiB\n", $NF, $5 / 1024 }'
}

# Static server for www/: loopback only, correct MIME type for .wasm (instantiateStreaming needs it).
# `no-cache` with validators (ETag from mtime and size, Last-Modified): the browser revalidates every
# file at each load, so a rebuild shows at the next reload, and an unchanged file is a 304 that
# keeps the browser's cached copy, including the wasm module it already compiled.
serve_www() {
    local port="$1"
    command -v python3 >/dev/null 2>&1 || die "step 'serve' failed: python3 is needed to serve the page"
    cd "$ROOT/www"
    exec python3 -c '
import http.server, os, sys
class Handler(http.server.SimpleHTTPRequestHandler):
    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map,
                      ".wasm": "application/wasm", ".js": "text/javascript", ".mjs": "text/javascript",
                      ".safetensors": "application/octet-stream", ".json": "application/json"}
    def send_head(self):
        self.etag = None
        path = self.translate_path(self.path)
        if os.path.isdir(path):
            path = os.path.join(path, "index.html")
        if os.path.isfile(path):
            st = os.stat(path)
            self.etag = "\"%x-%x\"" % (st.st_mtime_ns, st.st_size)
            if self.etag in [t.strip() for t in self.headers.get("If-None-Match", "").split(",")]:
                self.send_response(304)
                self.end_headers()
                return None
        return super().send_head()
    def end_headers(self):
        self.send_header("Cache-Control", "no-cache")
        if getattr(self, "etag", None):
            self.send_header("ETag", self.etag)
        super().end_headers()
    def log_message(self, *args):
        pass
http.server.ThreadingHTTPServer(("127.0.0.1", int(sys.argv[1])), Handler).serve_forever()
' "$port"
}

cmd_serve() {
    local port="${1:-8080}"
    # LUNAR_NO_BUILD=1 serves what is built already (the browser tests start the server that way).
    if [ "${LUNAR_NO_BUILD:-0}" != 1 ]; then
        cmd_setup
        cmd_build
    fi
    say "serving www/ on http://127.0.0.1:$port (Ctrl-C stops)"
    serve_www "$port"
}

cmd_test() {
    cmd_setup
    local started=$SECONDS
    say "wasm-pack test --node"
    (cd "$ROOT" && wasm-pack test --node) || die "step 'wasm-pack test --node' failed"
    say "cargo test (native)"
    (cd "$ROOT" && cargo test) || die "step 'cargo test' failed"
    if [ -f "$ROOT/tests/e2e/package.json" ]; then
        setup_browser
        cmd_build --dev
        say "browser tests (headless Chromium)"
        (cd "$ROOT/tests/e2e" && node --test) || die "step 'browser tests' failed"
    fi
    printf '    tests finished in %ds\n' $((SECONDS - started))
}

cmd_bench() {
    cmd_setup
    (cd "$ROOT" && bash tests/bench/run.sh "$@")
}

cmd_pretrain() {
    # Native only: the weights come from the same library code the page runs, trained on the CPU.
    say "lunar pretrain $* -> pretrained/"
    (cd "$ROOT" && cargo build --release --bin lunar) || die "step 'cargo build --release' failed"
    # The code's commit goes into every file made, so the table says what made it.
    local commit
    commit="$(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown)"
    git -C "$ROOT" diff --quiet HEAD -- src Cargo.toml Cargo.lock 2>/dev/null || commit="$commit+changes"
    (cd "$ROOT" && "$ROOT/target/release/lunar" pretrain --out-dir "$ROOT/pretrained" --commit "$commit" "$@") || die "step 'pretrain' failed"
}

# --- reliability: fuzzing and soak ---------------------------------------------------------------

FUZZ_TARGETS=(checkpoint demos config step sb3)

cmd_fuzz() {
    local seconds="${1:-600}"
    [ $# -gt 0 ] && shift
    local targets=("$@")
    [ ${#targets[@]} -gt 0 ] || targets=("${FUZZ_TARGETS[@]}")
    case "$seconds" in *[!0-9]* | '') die "fuzz: SECONDS must be a whole number, got '$seconds'" ;; esac
    # cargo-fuzz passes -Z flags to rustc (and -Cpasses=sancov-module for coverage). A nightly
    # accepts them; a stable rustc does with RUSTC_BOOTSTRAP=1, which makes it take unstable flags
    # (what Rust's own build does). Neither route needs a sanitizer runtime: see below.
    local cargo=(cargo) route
    if [ "${LUNAR_FUZZ_TOOLCHAIN:-auto}" != stable ] && command -v rustup >/dev/null 2>&1 \
        && rustc +nightly --version 2>/dev/null | grep -q nightly; then
        cargo=(cargo +nightly)
        route="$(rustc +nightly --version)"
    else
        export RUSTC_BOOTSTRAP=1
        route="$(rustc --version) with RUSTC_BOOTSTRAP=1"
    fi
    if cargo fuzz --version >/dev/null 2>&1; then
        skip "$(cargo fuzz --version)"
    else
        say "cargo install cargo-fuzz (a few minutes, once)"
        logged cargo-fuzz nice -n 10 cargo install cargo-fuzz
    fi
    say "fuzzing with $route"
    local failed=() t log
    for t in "${targets[@]}"; do
        # The corpus grows under fuzz/corpus (ignored by git); each target writes its own valid
        # seed files there at start-up. No sanitizer: the code is safe Rust, and panics, aborts,
        # overflows (-a: debug assertions) and runaway allocations are what is looked for.
        mkdir -p "$ROOT/fuzz/corpus/$t"
        log="$LOGS/fuzz-$t.log"
        say "fuzz $t for ${seconds}s (log: $log)"
        # Fork mode keeps fuzzing after a crash, so one run finds every distinct crash it can
        # reach in its time; each crashing input lands in fuzz/artifacts/<target>/.
        rm -rf "$ROOT/fuzz/artifacts/$t"
        mkdir -p "$ROOT/fuzz/artifacts/$t"
        (cd "$ROOT" && LUNAR_FUZZ_SEED_DIR="$ROOT/fuzz/corpus/$t" nice -n 10 "${cargo[@]}" fuzz run -s none -a "$t" \
            "$ROOT/fuzz/corpus/$t" -- -fork=1 -ignore_crashes=1 -ignore_ooms=1 -ignore_timeouts=1 \
            -max_total_time="$seconds" -timeout=30 -rss_limit_mb=2048 -malloc_limit_mb=1024 \
            -artifact_prefix="$ROOT/fuzz/artifacts/$t/") >"$log" 2>&1 || true
        local last execs cov crashes
        # Fork mode's status lines: "#<executions>: cov: <edges> ft: <features> corp: <inputs> ...".
        last="$(grep -E '^#[0-9]+:? .*cov: ' "$log" | tail -n 1)"
        execs="$(sed -nE 's/^#([0-9]+).*/\1/p' <<<"$last")"
        cov="$(sed -nE 's/.*(cov: [0-9]+ ft: [0-9]+ corp: [0-9]+).*/\1/p' <<<"$last")"
        crashes="$(find "$ROOT/fuzz/artifacts/$t" -type f | wc -l)"
        printf '    %s: %s executions in %ss (%s), %s crashing inputs\n' "$t" "${execs:-?}" "$seconds" "${cov:-no coverage line}" "$crashes"
        if [ "$crashes" -gt 0 ]; then
            find "$ROOT/fuzz/artifacts/$t" -type f -printf '      %p\n'
            failed+=("$t")
        fi
    done
    [ ${#failed[@]} -eq 0 ] || die "fuzz: crashes in ${failed[*]}"
}

cmd_soak() {
    cmd_setup
    say "native soak: 10M random steps, DQN memory (release)"
    (cd "$ROOT" && nice -n 10 cargo run --quiet --release --bin lunar -- soak) || die "step 'native soak' failed"
    say "wasm soak: 1M random steps (Node)"
    (cd "$ROOT" && nice -n 10 wasm-pack test --node -- --test soak -- --include-ignored --nocapture) || die "step 'wasm soak' failed"
}

case "${1:-}" in
    # Chromium and playwright-core too, so that the set-up is complete before a first test run.
    setup) cmd_setup; setup_browser ;;
    setup-browser) setup_browser ;;
    setup-toolchain) setup_toolchain ;;
    build) shift; cmd_setup; cmd_build "$@" ;;
    serve) shift; cmd_serve "$@" ;;
    test) cmd_test ;;
    bench) shift; cmd_bench "$@" ;;
    pretrain) shift; cmd_pretrain "$@" ;;
    fuzz) shift; cmd_fuzz "$@" ;;
    soak) cmd_soak ;;
    *) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 2 ;;
esac
