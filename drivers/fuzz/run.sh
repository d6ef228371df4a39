#!/usr/bin/env bash
# Builds the fuzz targets with libFuzzer coverage instrumentation on the stable toolchain
# (the flags cargo-fuzz uses, without a sanitizer) and runs each for SECONDS (default 15),
# starting from seeds/ and keeping the corpus in target/fuzz/corpus. Exits non-zero on any
# crash (the crashing input is left in target/fuzz/artifacts). With cargo-fuzz and nightly,
# `cargo +nightly fuzz run decode_frame` works on the same targets.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
seconds="${1:-15}"
out="$here/../../target/fuzz"
triple="$(rustc -vV | sed -n 's/^host: //p')"
export CARGO_TARGET_DIR="$out"
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares -Cdebug-assertions"
(cd "$here" && cargo build --release --bins --target "$triple")
for target in decode_frame can_config; do
  mkdir -p "$out/corpus/$target" "$out/artifacts/$target"
  echo "fuzzing $target for ${seconds}s"
  "$out/$triple/release/$target" -max_total_time="$seconds" -print_final_stats=1 \
    -artifact_prefix="$out/artifacts/$target/" "$out/corpus/$target" "$here/seeds/$target" 2>&1 \
    | grep -E '^(Done|stat::number_of_executed_units|#[0-9]+ +DONE)|ERROR|panicked' || true
  "$out/$triple/release/$target" -runs=0 "$out/corpus/$target" >/dev/null 2>&1 \
    || { echo "fuzz target $target fails on its corpus" >&2; exit 1; }
  if compgen -G "$out/artifacts/$target/*" >/dev/null; then
    echo "fuzz target $target crashed; inputs in $out/artifacts/$target" >&2
    exit 1
  fi
done
