#!/usr/bin/env bash
# The GPU benchmarks in one command (the device tool runs it from the repository root, after its
# wheel install line): the repo's results files are copied to $OUT and the runs append there, so
# what comes back is the old rows plus the new ones, ready to copy over benchmarks/.
#   time to solution with warm new targets (#7), whole throws at large batches (#8), the flight
#   phase alone (#8), the release NLP (#8), the scene's line search capped at 8 again against its 3
#   (#8), the loop carrying each step's whole mjx.Data again (#8); each with its own time limit so one slow
#   part cannot cost the others (about 640 s in all: more than one device call's 600 s, so set TTS_S lower).
# The device copies the working tree over git metadata that can be a stale commit's: name the tree
# that runs by its hash written out in the command (`MJXDART_COMMIT=07ad3f9 bash ...`: a `git
# rev-parse` run on the device would print the stale hash), or the rows say '<stale>+dirty'
# (mjxdart.results_file.git_commit).
set -u
: "${OUT:?OUT must name the output directory}"
cd "$(dirname "$0")"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
cp time_to_solution.csv "$OUT/tts.csv"; cp time_to_solution.log "$OUT/tts.log"
cp results.csv "$OUT/throughput.csv"; cp release_nlp.csv "$OUT/nlp.csv"
timeout "${TTS_S:-250}" python time_to_solution.py --warm --out "$OUT/tts.csv" 2>&1 | grep -v "^ " | tail -40
timeout "${THROUGHPUT_S:-150}" python throughput.py --batches 8192 32768 65536 --variants stop --throw default-plan \
  --out "$OUT/throughput.csv" 2>&1 | tail -8
timeout "${CARRY_S:-70}" python throughput.py --batches 32768 --variants whole-data --throw default-plan \
  --out "$OUT/throughput.csv" 2>&1 | tail -3  # the loop carrying the whole mjx.Data (before 2026-12-18), same batch
timeout "${LS_S:-70}" python throughput.py --batches 32768 --variants stop --throw default-plan --ls-iterations 8 \
  --out "$OUT/throughput.csv" 2>&1 | tail -3  # the scene's line search before 2026-12-18 (3 now), same batch
timeout "${FLIGHT_S:-40}" python -m mjxdart.cli bench --phase flight --out "$OUT/bench" 2>&1 | tail -8
timeout "${NLP_S:-60}" python release_nlp.py --problem search --starts 4096 --slsqp-starts 0 --repeats 1 \
  --out "$OUT/nlp.csv" 2>&1 | tail -6
