#!/usr/bin/env bash
# The GPU benchmarks (the device tool runs this from the repository root, after its wheel install
# line): the repo's results files are copied to $OUT and the runs append there, so what comes back
# is the old rows plus the new ones, ready to copy over benchmarks/. The parts, each with its own
# time limit so one slow part cannot cost the others (limits from the 2026-12-21 H100 calls):
#   tts         time to solution, then warm new targets (#7; the first target compiles, ~200 s)
#   throughput  whole throws at 8192, 32768 and 65536 lanes (#8)
#   small       whole throws at 256, 1024 and 4096 lanes (#8 asks for the curve from 256; with flight and nlp 120 s in all on the 2026-12-22 H100)
#   newton      whole throws at 32768 stepped by mjx.step, then by mjxdart.newton.step (the default), one process (#8)
#   flightloop  whole throws at 32768 with the flight scanning its whole horizon, then stopping at the board (the default)
#   tolerance   the solver's stopping tolerance: MuJoCo's 1e-8 against the scene's 1e-4, one process (#8)
#   big         98304 lanes, the largest batch measured to fit (131072 asked XLA for 73.9 GiB)
#   ls          the scene's line search capped at 8 again against its 3 (#8)
#   flight      the flight phase alone (#8), rows appended to flight_phase.csv
#   nlp         the release NLP (#8)
# All of them take ~1270 s, more than one device call's 600 s: choose with PARTS, e.g.
# `PARTS="tts flight nlp"` in one call and `PARTS="throughput tolerance big"` in the next.
# The device copies the working tree over git metadata that can be a stale commit's: name the tree
# that runs by its hash written out in the command (`MJXDART_COMMIT=07ad3f9 bash ...`: a `git
# rev-parse` run on the device would print the stale hash), or the rows say '<stale>+dirty'
# (mjxdart.results_file.git_commit).
set -u
: "${OUT:?OUT must name the output directory}"
PARTS=" ${PARTS-tts throughput small newton flightloop tolerance big ls flight nlp} "  # unset: all; PARTS="": none (only the copies)
cd "$(dirname "$0")"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
cp time_to_solution.csv "$OUT/tts.csv"; cp time_to_solution.log "$OUT/tts.log"
cp results.csv "$OUT/throughput.csv"; cp release_nlp.csv "$OUT/nlp.csv"; cp flight_phase.csv "$OUT/flight_phase.csv"
part() { [[ "$PARTS" == *" $1 "* ]]; }
throw() {  # throughput.py on the default plan under a time limit: throw LIMIT_S ARGS...
  timeout "$1" python throughput.py --variants stop --throw default-plan --out "$OUT/throughput.csv" "${@:2}" 2>&1 \
    | grep -v warp | tail -8
}
part tts && timeout "${TTS_S:-280}" python time_to_solution.py --warm --out "$OUT/tts.csv" 2>&1 | grep -v "^ " | tail -40
part throughput && throw "${THROUGHPUT_S:-200}" --batches 8192 32768 65536
part small && throw "${SMALL_S:-150}" --batches 256 1024 4096
part newton && throw "${NEWTON_S:-150}" --batches 32768 --newton mjx lazy
part flightloop && throw "${FLIGHTLOOP_S:-150}" --batches 32768 --flight-loop scan stop
part tolerance && throw "${TOL_S:-140}" --batches 32768 --tolerance 1e-8 1e-4
part big && throw "${BIG_S:-120}" --batches 98304
part ls && throw "${LS_S:-90}" --batches 32768 --ls-iterations 8
part flight && timeout "${FLIGHT_S:-100}" python -m mjxdart.cli bench --phase flight --out "$OUT/bench" 2>&1 | tail -8 \
  && python -c "import csv, sys; from mjxdart.results_file import append_rows; \
append_rows(sys.argv[1], list(csv.DictReader(open(sys.argv[2]))))" "$OUT/flight_phase.csv" "$OUT/bench/bench_flight.csv"
part nlp && timeout "${NLP_S:-120}" python release_nlp.py --problem search --starts 4096 --slsqp-starts 0 --repeats 1 \
  --out "$OUT/nlp.csv" 2>&1 | tail -6
exit 0
