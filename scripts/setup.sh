#!/usr/bin/env bash
# One idempotent set-up step for explorer on Debian 12 (bookworm) or Debian 13 (trixie).
#
#   sudo bash scripts/setup.sh            install what is missing
#   bash scripts/setup.sh --check         only report; exit 1 when something is missing
#
# Installs: the apt packages below, a Python 3.11 venv with the pinned dependencies,
# Pyomo's PyNumero library (so Ipopt works through Pyomo), and CBMC + kissat + CaDiCaL.
# Every step first checks whether its result is already there and working, so a second run
# takes seconds and changes nothing.
#
# Overrides (for testing a fresh install without touching the shared checkout):
#   EXPLORER_VENV   the venv folder      (default: <project>/.venv)
#   EXPLORER_TOOLS  the tools folder     (default: <project>/.tools)
# The package reads EXPLORER_TOOLS too, so point both set-up and run time at the same place.
set -euo pipefail

PROJECT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$(realpath -m "${EXPLORER_VENV:-$PROJECT/.venv}")"
TOOLS="$(realpath -m "${EXPLORER_TOOLS:-$PROJECT/.tools}")"

# Apt packages the project needs on both releases; add to this list (one place) when a part
# needs more. main() adds the release-specific ones (Python 3.11 on 12, CBMC on 13).
APT_PACKAGES=(libamplsolver-dev cmake make g++ gcc chromium)
APT_PACKAGES_BOOKWORM=(python3 python3-venv)  # Debian 12's python3 is 3.11
APT_PACKAGES_TRIXIE=(cbmc kissat cadical)             # Debian 13 has no python3.11 package to add

# Debian 13 packages that give CBMC on Debian 12 (unpacked privately, never into /).
CBMC_DEBS=(cbmc minisat libc6 libstdc++6 libgcc-s1 kissat cadical)
SAT_TOOLS=(kissat cadical)  # external SAT solvers: kissat for double, CaDiCaL for fixed point
CBMC_TOOLS=(cbmc goto-cc goto-instrument)

ASL_INCLUDE_DIR=/usr/include/ampl-netlib-solvers
ASL_LIBRARY=/usr/lib/x86_64-linux-gnu/libamplsolver.so

log() { printf '[setup] %s\n' "$*"; }
die() { printf '[setup] ERROR: %s\n' "$*" >&2; exit 1; }
now_ms() { echo $(($(date +%s%N) / 1000000)); }
since() { local ms=$(($(now_ms) - $1)); printf '%d.%d' $((ms / 1000)) $((ms % 1000 / 100)); }

CHECK_ONLY=0
PENDING=0

# In --check mode a step calls `pending WHAT` instead of doing WHAT, then returns.
check_only() { [[ $CHECK_ONLY -eq 1 ]]; }
pending() {
  STEP_RESULT="MISSING: would $*"
  PENDING=$((PENDING + 1))
}

# run_step NAME FUNCTION: runs FUNCTION, then prints what it did and how long it took.
# A step reports what it did by setting STEP_RESULT.
run_step() {
  local name=$1 fn=$2 start
  start=$(now_ms)
  STEP_RESULT=""
  "$fn"
  printf '[setup] %-6s %s (%s s)\n' "$name" "$STEP_RESULT" "$(since "$start")"
}

os_codename() {
  # shellcheck disable=SC1091
  (. /etc/os-release && echo "${VERSION_CODENAME:-unknown}")
}

need_root() {
  [[ $(id -u) -eq 0 ]] || die "$1 needs root: run  sudo bash scripts/setup.sh"
}

# --- apt ----------------------------------------------------------------------------------
installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q 'install ok installed'; }

step_apt() {
  local missing=() pkg
  for pkg in "${APT_PACKAGES[@]}"; do installed "$pkg" || missing+=("$pkg"); done
  if [[ ${#missing[@]} -eq 0 ]]; then
    STEP_RESULT="all ${#APT_PACKAGES[@]} apt packages already installed"
    return
  fi
  if check_only; then pending "apt-get install ${missing[*]}"; return; fi
  need_root "installing ${missing[*]}"
  log "apt-get install ${missing[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
  STEP_RESULT="installed ${missing[*]}"
}

# --- Python venv --------------------------------------------------------------------------
find_python() {
  local candidate
  for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null &&
      "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
      command -v "$candidate"
      return
    fi
  done
  die "Python 3.11 not found (need python3.11, or python3 that is 3.11; Debian 13's python3 is 3.13 and pyproject.toml requires 3.11)"
}

# The stamp records what the venv was installed from; pip runs only when it changes.
venv_stamp() {
  {
    echo "$PROJECT"
    sha256sum "$PROJECT/pyproject.toml"
    [[ -f $PROJECT/requirements.lock ]] && sha256sum "$PROJECT/requirements.lock"
    true
  } | sha256sum | cut -d' ' -f1
}

step_venv() {
  local stamp_file="$VENV/.explorer-setup-stamp" stamp created=""
  stamp=$(venv_stamp)
  if [[ -x $VENV/bin/python && -f $stamp_file && $(cat "$stamp_file") == "$stamp" ]]; then
    STEP_RESULT="venv $VENV up to date"
    return
  fi
  if check_only; then pending "pip install -e '.[test]' into $VENV"; return; fi
  if [[ ! -x $VENV/bin/python ]]; then
    "$(find_python)" -m venv "$VENV"
    created="created venv, "
  fi
  "$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' ||
    die "$VENV is not a Python 3.11 venv; remove it and run this again"
  local constraints=()
  [[ -f $PROJECT/requirements.lock ]] && constraints=(-c "$PROJECT/requirements.lock")
  local pip_log="$VENV/.explorer-setup-pip.log"
  log "pip install -e '.[test]' into $VENV (log: $pip_log)"
  # pip's log goes to a file: this machine's pip configuration warns once per package.
  if ! "$VENV/bin/python" -m pip install -e "$PROJECT[test]" "${constraints[@]}" >"$pip_log" 2>&1; then
    grep -v "^WARNING: Location 'file:" "$pip_log" | tail -30 >&2
    die "pip install failed; full log: $pip_log"
  fi
  # pyproject pins torch; make sure nothing pulled in a different (e.g. CUDA) build.
  "$VENV/bin/python" - <<'EOF'
import importlib.metadata as md, re, sys
pins = {}
for req in md.requires("explorer") or []:
    m = re.match(r"^([A-Za-z0-9_.-]+)==([^;\s]+)", req)
    if m:
        pins[m.group(1)] = m.group(2)
bad = [f"{n} {md.version(n)} != {v}" for n, v in pins.items()
       if md.version(n).split("+")[0] != v.split("+")[0]]
if bad:
    sys.exit("installed versions differ from pyproject pins: " + "; ".join(bad))
EOF
  echo "$stamp" >"$stamp_file"
  STEP_RESULT="${created}installed pinned dependencies"
}

# --- Ipopt through Pyomo (PyNumero's ASL library) -----------------------------------------
venv_python() { PYOMO_CONFIG_DIR="$TOOLS/pyomo" "$VENV/bin/python" "$@"; }

ampl_interface_available() {
  venv_python -c 'from pyomo.contrib.pynumero.asl import AmplInterface as A; raise SystemExit(not A.available())' \
    2>/dev/null
}

# A real solve: min (x-2)^2 + 1 has optimum 1 at x = 2.
ipopt_solves() {
  venv_python - <<'EOF'
import pyomo.environ as pyo
m = pyo.ConcreteModel()
m.x = pyo.Var(initialize=0.0)
m.o = pyo.Objective(expr=(m.x - 2.0) ** 2 + 1.0)
pyo.SolverFactory("cyipopt").solve(m, options={"print_level": 0})
assert abs(pyo.value(m.x) - 2.0) < 1e-6 and abs(pyo.value(m.o) - 1.0) < 1e-9, pyo.value(m.x)
EOF
}

step_ipopt() {
  if ampl_interface_available; then
    STEP_RESULT="PyNumero library present in $TOOLS/pyomo"
  elif check_only; then
    pending "build PyNumero into $TOOLS/pyomo"
    return
  else
    [[ -f $ASL_LIBRARY ]] || die "$ASL_LIBRARY missing (apt package libamplsolver-dev)"
    mkdir -p "$TOOLS/pyomo"
    log "building PyNumero against Debian's ASL into $TOOLS/pyomo"
    local build_log="$TOOLS/pyomo/build.log"
    if ! (cd "$(mktemp -d)" && venv_python -m pyomo.contrib.pynumero.build \
      -DBUILD_AMPLASL_IF_NEEDED=OFF -DBUILD_AMPLASL=OFF \
      -DASL_INCLUDE_DIR="$ASL_INCLUDE_DIR" -DASL_LIBRARY="$ASL_LIBRARY") >"$build_log" 2>&1; then
      tail -30 "$build_log" >&2
      die "PyNumero build failed; full log: $build_log"
    fi
    ampl_interface_available || die "PyNumero built but AmplInterface is not available"
    STEP_RESULT="built PyNumero into $TOOLS/pyomo"
  fi
  ipopt_solves || die "Ipopt (cyipopt) failed a tiny solve; to rebuild: rm -r $TOOLS/pyomo, run again"
  STEP_RESULT+="; tiny solve OK"
}

# --- CBMC + kissat + CaDiCaL ------------------------------------------------------------
cbmc_works() { "$TOOLS/bin/cbmc" --version >/dev/null 2>&1; }

# Mirror URIs of the machine's own Debian suite (never a hard-coded host).
# debian_mirrors CODENAME [DEB822_FILE] [ONE_LINE_FILE]
debian_mirrors() {
  local codename=$1 deb822=${2:-/etc/apt/sources.list.d/debian.sources}
  local one_line=${3:-/etc/apt/sources.list}
  if [[ -f $deb822 ]]; then
    # deb822: stanzas separated by blank lines; take URIs of stanzas listing our suite.
    awk -v suite="$codename" '
      function flush() { if (has && uris != "") print uris; has = 0; uris = "" }
      /^[[:space:]]*$/ { flush(); next }
      /^URIs:/   { sub(/^URIs:[[:space:]]*/, ""); uris = $0 }
      /^Suites:/ { for (i = 2; i <= NF; i++) if ($i == suite) has = 1 }
      END { flush() }' "$deb822" | tr ' ' '\n'
  fi
  if [[ -f $one_line ]]; then
    # one-line format: deb [options] URI SUITE COMPONENTS...
    sed -E 's/\[[^]]*\]//' "$one_line" |
      awk -v suite="$codename" '$1 == "deb" && $3 == suite { print $2 }'
  fi
}

write_tool_wrapper() {
  local tool=$1
  cat >"$TOOLS/bin/$tool" <<'EOF'
#!/usr/bin/env bash
# Runs a Debian 13 binary unpacked in ../cbmc/root with that folder's own glibc.
# LD_LIBRARY_PATH stays unset so children (cbmc runs the system `gcc -E`) keep the system libc.
ROOT="$(cd "$(dirname "$(readlink -f "${BASH_SOURCE[0]}")")/../cbmc/root" && pwd)"
unset LD_LIBRARY_PATH LD_PRELOAD
exec "$ROOT/usr/lib/x86_64-linux-gnu/ld-linux-x86-64.so.2" \
  --library-path "$ROOT/usr/lib/x86_64-linux-gnu:$ROOT/usr/lib" \
  "$ROOT/usr/bin/TOOL" "$@"
EOF
  sed -i "s|/usr/bin/TOOL|/usr/bin/$tool|" "$TOOLS/bin/$tool"
  chmod 755 "$TOOLS/bin/$tool"
}

install_cbmc_private() {
  local apt_dir="$TOOLS/cbmc/apt" root="$TOOLS/cbmc/root" mirrors keyring
  mapfile -t mirrors < <(debian_mirrors "$(os_codename)" | sort -u)
  [[ ${#mirrors[@]} -gt 0 ]] || die "no Debian mirror found in /etc/apt sources"
  keyring=/usr/share/keyrings/debian-archive-keyring.gpg
  [[ -f $keyring ]] || die "$keyring missing (apt package debian-archive-keyring)"
  rm -rf "$apt_dir"
  mkdir -p "$apt_dir/lists/partial" "$apt_dir/cache/archives/partial" "$apt_dir/debs"
  local mirror
  for mirror in "${mirrors[@]}"; do
    printf 'deb [signed-by=%s] %s trixie main\n' "$keyring" "$mirror"
  done >"$apt_dir/sources.list"
  # Private sources, lists, cache and an empty status: the system's apt state is untouched.
  local opts=(-o "Dir::Etc::SourceList=$apt_dir/sources.list" -o Dir::Etc::SourceParts=/dev/null
    -o "Dir::State::Lists=$apt_dir/lists" -o "Dir::Cache=$apt_dir/cache"
    -o Dir::State::status=/dev/null -o Dir::Etc::Preferences=/dev/null
    -o Dir::Etc::PreferencesParts=/dev/null -o APT::Sandbox::User=root
    -o Acquire::Check-Valid-Until=false)  # a snapshot mirror's trixie Release may be "expired"
  log "apt-get download (trixie) ${CBMC_DEBS[*]} from ${mirrors[*]}"
  apt-get "${opts[@]}" update -qq
  (cd "$apt_dir/debs" && apt-get "${opts[@]}" download -qq "${CBMC_DEBS[@]}")
  # Unpack into a fresh folder, then swap it in, so an interrupted run leaves no half root.
  rm -rf "$root.new"
  mkdir -p "$root.new"
  local deb
  for deb in "$apt_dir"/debs/*.deb; do dpkg -x "$deb" "$root.new"; done
  rm -rf "$root"
  mv "$root.new" "$root"
  rm -rf "$apt_dir/lists" "$apt_dir/cache" "$apt_dir/debs"  # 25 MiB no longer needed
  mkdir -p "$TOOLS/bin"
  local tool
  for tool in "${CBMC_TOOLS[@]}"; do write_tool_wrapper "$tool"; done
  # The SAT solvers may run natively on Debian 12 (old glibc); wrap each one that does not.
  for tool in "${SAT_TOOLS[@]}"; do
    ln -sfn "../cbmc/root/usr/bin/$tool" "$TOOLS/bin/$tool"
    if ! "$TOOLS/bin/$tool" --version >/dev/null 2>&1; then
      rm -f "$TOOLS/bin/$tool"
      write_tool_wrapper "$tool"
    fi
  done
}

link_system_cbmc() {
  mkdir -p "$TOOLS/bin"
  local tool
  for tool in "${CBMC_TOOLS[@]}" "${SAT_TOOLS[@]}"; do
    ln -sfn "$(command -v "$tool")" "$TOOLS/bin/$tool"
  done
}

# Proves a tiny property (exit 0) and refutes a false one (exit 10).
cbmc_verifies() {
  local dir rc=0
  dir=$(mktemp -d)
  printf 'int main(){unsigned x; __CPROVER_assume(x < 10); __CPROVER_assert(x + 1 > x, "ok"); return 0;}\n' >"$dir/ok.c"
  printf 'int main(){unsigned x; __CPROVER_assume(x < 10); __CPROVER_assert(x < 5, "bad"); return 0;}\n' >"$dir/bad.c"
  local sat=()
  [[ -x $TOOLS/bin/kissat ]] && sat=(--external-sat-solver "$TOOLS/bin/kissat")
  "$TOOLS/bin/cbmc" "${sat[@]}" "$dir/ok.c" >"$dir/ok.log" 2>&1 || rc=1
  "$TOOLS/bin/cbmc" "${sat[@]}" "$dir/bad.c" >"$dir/bad.log" 2>&1 || [[ $? -eq 10 ]] || rc=1
  grep -q 'VERIFICATION SUCCESSFUL' "$dir/ok.log" || rc=1
  grep -q 'VERIFICATION FAILED' "$dir/bad.log" || rc=1
  [[ $rc -eq 0 ]] || { cat "$dir/ok.log" "$dir/bad.log" >&2; }
  rm -rf "$dir"
  return $rc
}

step_cbmc() {
  local codename
  codename=$(os_codename)
  if cbmc_works && [[ -x $TOOLS/bin/cadical ]]; then
    STEP_RESULT="CBMC already in $TOOLS/bin"
  elif check_only; then
    pending "install CBMC into $TOOLS/bin"
    return
  elif [[ $codename == bookworm ]]; then
    need_root "downloading CBMC"
    install_cbmc_private
    STEP_RESULT="unpacked Debian 13 CBMC into $TOOLS/cbmc/root"
  else
    # Debian 13 and later ship cbmc and kissat; step_apt installed them.
    link_system_cbmc
    STEP_RESULT="linked system CBMC into $TOOLS/bin"
  fi
  cbmc_works || die "$TOOLS/bin/cbmc --version fails"
  cbmc_verifies || die "CBMC failed its tiny proof/refutation check"
  STEP_RESULT+="; $("$TOOLS/bin/cbmc" --version | head -1), tiny check OK"
}

# --- ownership ----------------------------------------------------------------------------
# Under sudo, give the created folders back to the calling user (only when they differ,
# so a warm run does not walk the whole venv).
step_owner() {
  STEP_RESULT="nothing to change"
  check_only && return 0
  [[ $(id -u) -eq 0 && -n ${SUDO_UID:-} && ${SUDO_UID} != 0 ]] || return 0
  local dir
  for dir in "$VENV" "$TOOLS"; do
    if [[ -e $dir && $(stat -c %u "$dir") != "$SUDO_UID" ]]; then
      chown -R "$SUDO_UID:${SUDO_GID:-$SUDO_UID}" "$dir"
      STEP_RESULT="gave $VENV and $TOOLS to uid $SUDO_UID"
    fi
  done
}

usage() {
  sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'
}

main() {
  case ${1:-} in
    "") ;;
    --check) CHECK_ONLY=1 ;;
    -h | --help) usage; return 0 ;;
    *) usage >&2; die "unknown argument: $1" ;;
  esac
  local start codename
  start=$(now_ms)
  codename=$(os_codename)
  case $codename in
    bookworm) APT_PACKAGES+=("${APT_PACKAGES_BOOKWORM[@]}") ;;
    trixie | forky | sid) APT_PACKAGES+=("${APT_PACKAGES_TRIXIE[@]}") ;;
    *) die "unsupported OS '$codename': this script supports Debian 12 (bookworm) and 13 (trixie)" ;;
  esac
  log "project $PROJECT (Debian $codename); venv $VENV; tools $TOOLS"
  if ! check_only; then
    # One set-up at a time per tools folder (two set-ups on one machine, or CI retries, may overlap).
    mkdir -p "$TOOLS"
    exec 9>>"$TOOLS/.setup.lock"
    flock 9
  fi
  run_step apt step_apt
  run_step venv step_venv
  run_step ipopt step_ipopt
  run_step cbmc step_cbmc
  run_step owner step_owner
  if check_only && [[ $PENDING -gt 0 ]]; then
    log "$PENDING step(s) missing: run  sudo bash scripts/setup.sh"
    return 1
  fi
  log "done in $(since "$start") s"
}

# Sourcing the file (tests do) defines the functions without running anything.
if [[ ${BASH_SOURCE[0]} == "$0" ]]; then
  main "$@"
fi
