# Sourced by the sweep scripts. Why: the software renderer (Mesa's swrast, what MUJOCO_GL=egl gives on
# a machine without a GPU) segfaults now and then under threaded rendering (3 in 3.3 hours of two
# sweeps on the project's 2-core machine), killing the whole multirun. Every stage resumes where it
# stopped (finished runs are reused, an evaluation resumes at its last wave), so a rerun loses nothing.

# resuming CMD...: run CMD; when a crash signal killed it (SIGSEGV, SIGBUS, SIGABRT), run it again, at
# most OTTER_SWEEP_RETRIES times (default 3). Any other failure, or Ctrl-C, ends the script as it was.
resuming() {
  local tries=${OTTER_SWEEP_RETRIES:-3} n=0 rc
  while true; do
    rc=0
    "$@" || rc=$?
    case $rc in
      134|135|139)
        if [ "$n" -ge "$tries" ]; then
          echo "sweeps: '$*' died of signal $((rc - 128)) again; giving up after $tries reruns" >&2
          return "$rc"
        fi
        n=$((n + 1))
        echo "sweeps: '$*' died of signal $((rc - 128)); rerunning it (it resumes), rerun $n of $tries" >&2 ;;
      *) return "$rc" ;;
    esac
  done
}
