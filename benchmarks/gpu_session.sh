#!/usr/bin/env bash
# The GPU benchmarks in one command (the device tool runs it from the repository root, after its
# wheel install line): the repo's results files are copied to $OUT and the runs append there, so
# what comes back is the old rows plus the new ones, ready to copy over benchmarks/.
#   time to solution with warm new targets (#7; the first target compiles for ~200 s on an H100),
#   whole throws at large batches (#8), the scene's line search capped at 8 again against its 3
#   (#8), the flight phase alone (#8), the release NLP (#8); each with its own time limit so one slow
#   part cannot cost the others. That is about 640 s in all, more than one device call's 600 s: run
#   it in two calls, e.g. `SKIP_TTS=1` in one and `ONLY_TTS=1` in the other.
# The device copies the working tree over git metadata that can be a stale commit's: name the tree
# that runs by its hash written out in the command (`MJXDART_COMMIT=07ad3f9 bash ...`: a `git
# rev-parse` run on the device would print the stale hash), or the rows say '<stale>+dirty'
# (mjxdart.results_file.git_commit).
set -u
: "${OUT:?OUT must name the output directory}"
cd "$(dirname "$0")"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
cp time_to_solution.csv "$OUT/tts.csv"; cp time_to_solution.log "$OUT/tts.log"
cp results.csv "$OUT/throughput.csv"; cp release_nlp.csv "$OUT/nlp.csv"; cp flight_phase.csv "$OUT/flight_phase.csv"
# Limits from the 2026-12-21 H100 calls: the time to solution took 213 s, a 190 s limit cut it short.
if [ -z "${SKIP_TTS:-}" ]; then
  timeout "${TTS_S:-260}" python time_to_solution.py --warm --out "$OUT/tts.csv" 2>&1 | grep -v "^ " | tail -40
fi
[ -n "${ONLY_TTS:-}" ] && exit 0
timeout "${THROUGHPUT_S:-200}" python throughput.py --batches 8192 32768 65536 --variants stop --throw default-plan \
  --out "$OUT/throughput.csv" 2>&1 | tail -8
timeout "${LS_S:-90}" python throughput.py --batches 32768 --variants stop --throw default-plan --ls-iterations 8 \
  --out "$OUT/throughput.csv" 2>&1 | tail -3  # the scene's line search before 2026-12-18 (3 now), same batch
timeout "${FLIGHT_S:-100}" python -m mjxdart.cli bench --phase flight --out "$OUT/bench" 2>&1 | tail -8 \
  && tail -n +2 "$OUT/bench/bench_flight.csv" >> "$OUT/flight_phase.csv"
timeout "${NLP_S:-120}" python release_nlp.py --problem search --starts 4096 --slsqp-starts 0 --repeats 1 \
  --out "$OUT/nlp.csv" 2>&1 | tail -6
