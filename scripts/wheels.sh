#!/usr/bin/env bash
# Builds, repairs and tests the wheels of every CPython the package declares (its
# "Programming Language :: Python :: 3.N" classifiers), as a user would get them:
#   1. `python -m build`: the sdist, and from it the wheel for .venv's Python; the other versions'
#      wheels are built from the same sdist (pip wheel, in each version's own fresh venv);
#   2. `auditwheel repair`: a manylinux wheel that carries its own OpenMP runtime (libgomp); the
#      extension may link nothing else but the C/C++ runtimes (checked on readelf's NEEDED list);
#   3. the repaired wheel installed into that fresh virtual environment with its [test] extra, and
#      the test suite run there from a copy of tests/ outside the source tree, so that
#      `import optistrain` is the installed wheel (checked), not python/optistrain.
# Prints each wheel's size, auditwheel's verdict, the libraries it links, and the time of each step.
# Wheels are left in dist/wheelhouse/. Needs .venv with the [dist] extra (scripts/install.sh --dev).
# Usage: bash scripts/wheels.sh [--pythons "3.11 3.12"]   (default: every declared version)
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

pythons=""
if [[ "${1:-}" == "--pythons" ]]; then pythons=$2; fi
if [[ -z "$pythons" ]]; then
  pythons=$(.venv/bin/python - <<'EOF'
import re, tomllib
meta = tomllib.load(open("pyproject.toml", "rb"))["project"]
print(" ".join(m.group(1) for c in meta["classifiers"] if (m := re.fullmatch(r"Programming Language :: Python :: (3\.\d+)", c))))
EOF
)
fi
export PATH="$root/.venv/bin:$PATH"   # auditwheel needs patchelf on PATH
# The C++ core compiles the same for every CPython: ccache serves it from the first build.
if command -v ccache >/dev/null; then
  export SKBUILD_CMAKE_DEFINE="CMAKE_CXX_COMPILER_LAUNCHER=ccache"
  export CCACHE_DIR="${CCACHE_DIR:-$root/build/ccache}" CCACHE_NOHASHDIR=1
fi

# The interpreter of one minor version: the newest pyenv build of it, else pythonX.Y on PATH.
find_python() {
  local v=$1 full
  if command -v pyenv >/dev/null; then
    full=$(pyenv versions --bare | grep -E "^${v//./\\.}\.[0-9]+$" | sort -V | tail -1 || true)
    if [[ -n "$full" ]]; then echo "$(pyenv root)/versions/$full/bin/python$v"; return; fi
  fi
  command -v "python$v" || { echo "no Python $v found (pyenv versions, or python$v on PATH)" >&2; return 1; }
}

now() { date +%s; }
secs() { echo $(( $2 - $1 )); }
# cpu_now VAR: VAR = CPU seconds (user + system) of this shell's finished children so far, on a
# machine shared with other jobs the steadier figure. `times` must run in this shell itself (a
# $(...) subshell starts its own count from zero), hence the variable name instead of an echo.
cpu_now() {
  times > "$work/times"
  printf -v "$1" "%s" "$(tail -1 "$work/times" | awk '{ t = 0; for (i = 1; i <= 2; i++) { split($i, p, "m"); sub("s", "", p[2]); t += p[1] * 60 + p[2] } printf "%.0f", t }')"
}

work=$(mktemp -d "${TMPDIR:-/tmp}/optistrain-wheels.XXXXXX")
trap 'rm -rf "$work"' EXIT
raw=$work/raw
wheelhouse=$root/dist/wheelhouse
rm -rf "$wheelhouse" && mkdir -p "$raw" "$wheelhouse"
# The data tests look for ../shared beside the tests' parent folder, as beside a clone.
[[ -d "$root/../shared" ]] && ln -s "$(cd "$root/../shared" && pwd)" "$work/shared"

main_v=$(.venv/bin/python -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
what="--sdist"   # the wheel of .venv's Python too when it is one of those asked for
[[ " $pythons " == *" $main_v "* ]] && what=""
echo "== python -m build $what (Python $main_v)"
t0=$(now); cpu_now c0
.venv/bin/python -m build $what --outdir "$raw" . > "$work/build-main.log" 2>&1 || { tail -30 "$work/build-main.log"; exit 1; }
sdist=$(ls "$raw"/*.tar.gz)
cpu_now c1; main_build_s="$(secs "$t0" "$(now)")/$(( c1 - c0 ))"
echo "sdist: $(basename "$sdist") ($(du -k "$sdist" | cut -f1) KiB); built in ${main_build_s} s (wall/CPU)$([[ -z $what ]] && echo ", with the cp${main_v/./} wheel from it")"

# Libraries the extension may need once repaired: the vendored libgomp and the C/C++ runtimes
# (glibc's libc, libm and dynamic loader, libgcc_s, libstdc++).
allowed='^(libgomp-[0-9a-f]+\.so[.0-9]*|libstdc\+\+\.so\.6|libm\.so\.6|libgcc_s\.so\.1|libc\.so\.6|ld-linux[-_a-z0-9]*\.so\.[0-9])$'

summary=$work/summary.tsv
failed=0
for v in $pythons; do
  echo
  echo "== CPython $v"
  tag="cp${v/./}"
  log=$work/$tag.log
  if ! (
    set -euo pipefail
    py=$(find_python "$v")
    venv=$work/venv-$tag
    t=$(now); cpu_now c
    "$py" -m venv "$venv"
    cpu_now c1; venv_s=$(secs "$t" "$(now)"); venv_c=$(( c1 - c ))
    t=$(now); cpu_now c
    wheel=$(ls "$raw"/*-"$tag"-"$tag"-*.whl 2>/dev/null || true)
    if [[ -z "$wheel" ]]; then
      "$venv/bin/python" -m pip wheel -q --no-deps -w "$raw" "$sdist" > "$log" 2>&1 || { tail -30 "$log"; exit 1; }
      wheel=$(ls "$raw"/*-"$tag"-"$tag"-*.whl)
      cpu_now c1; build_s="$(secs "$t" "$(now)")/$(( c1 - c ))"
    else
      build_s=$main_build_s   # built above by python -m build
    fi
    t=$(now)
    auditwheel repair -w "$wheelhouse" "$wheel" > "$log" 2>&1 || { cat "$log"; exit 1; }
    repaired=$(ls "$wheelhouse"/*-"$tag"-"$tag"-*.whl)
    repair_s=$(secs "$t" "$(now)")
    echo "wheel: $(basename "$repaired"): $(du -k "$repaired" | cut -f1) KiB (before repair $(du -k "$wheel" | cut -f1) KiB)"
    auditwheel show "$repaired" | tr -s ' \n' ' ' | fold -s -w 100; echo
    x=$work/unpacked-$tag
    mkdir -p "$x" && (cd "$x" && "$venv/bin/python" -m zipfile -e "$repaired" .)
    so=$(ls "$x"/optistrain/_core*.so)
    needed=$(readelf -d "$so" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p')
    echo "extension links (readelf NEEDED): $(echo $needed)"
    echo "vendored: $(ls "$x"/optistrain.libs 2>/dev/null | tr '\n' ' ')"
    bad=$(echo "$needed" | grep -Ev "$allowed" || true)
    [[ -z "$bad" ]] || { echo "FAIL: the extension links more than libgomp and the C/C++ runtimes: $bad"; exit 1; }
    t=$(now); cpu_now c
    "$venv/bin/python" -m pip install -q "$repaired[test]" > "$log" 2>&1 || { tail -30 "$log"; exit 1; }
    cpu_now c1; install_s="$(( venv_s + $(secs "$t" "$(now)") ))/$(( venv_c + c1 - c ))"
    run=$work/run-$tag
    mkdir -p "$run" && cp -r tests pyproject.toml README.md "$run"/
    origin=$(cd "$run" && "$venv/bin/python" -c "import optistrain; print(optistrain.__file__)")
    echo "import optistrain -> $origin"
    [[ "$origin" == "$venv"/lib/*/site-packages/optistrain/__init__.py ]] || { echo "FAIL: not the installed wheel"; exit 1; }
    t=$(now); cpu_now c
    rc=0
    # The main run of scripts/test.sh has run the whole suite; against each wheel the tests not
    # marked slow (tests/conftest.py: SLOW_MODULES), or all of them with OPTISTRAIN_WHEEL_SUITE=all.
    select=(-m "not slow")
    [[ "${OPTISTRAIN_WHEEL_SUITE:-}" == all ]] && select=(--ignore=tests/test_docs.py)
    (cd "$run" && "$venv/bin/python" -m pytest -q -p no:cacheprovider "${select[@]}") || rc=$?
    cpu_now c1; suite_s="$(secs "$t" "$(now)")/$(( c1 - c ))"
    result=passed; (( rc == 0 )) || result=FAILED
    printf "%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n" "$v" "$(basename "$repaired")" "$(du -k "$repaired" | cut -f1)" \
      "$build_s" "$repair_s" "$install_s" "$suite_s" "$result" >> "$summary"
    exit $rc
  ); then
    failed=1
    echo "CPython $v: FAILED"
    grep -q "^$v"$'\t' "$summary" 2>/dev/null || printf "%s\t-\t-\t-\t-\t-\t-\tFAILED\n" "$v" >> "$summary"
  fi
done

echo
echo "== wheels (dist/wheelhouse)"
echo "times in s, wall/CPU (CPU: user + system of all processes, the figure to trust on a shared machine);"
echo "install = fresh venv + the wheel with its [test] extra; suite = the test suite against the installed wheel"
fmt="%-6s %-58s %5s %9s %7s %9s %9s %7s\n"
printf "$fmt" python wheel KiB build repair install suite result
while IFS=$'\t' read -r v w k b r i s res; do
  printf "$fmt" "$v" "$w" "$k" "$b" "$r" "$i" "$s" "$res"
done < "$summary"
exit $failed
