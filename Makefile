# The two README commands. Both install what is missing (as root), configure and build.
#   make demo   simulate the bundled D12 default (trace and modes), calibrate the simple model
#               on the bundled test-bed campaign, write a sensitivity report and diagnose the
#               simple model's gap on that campaign, all in one HTML report (build/demo/report.html)
#   make test   build and run the whole test suite through ctest
# and, for hardening (README "Limits and safety"):
#   make sanitize      the suite built with AddressSanitizer + UndefinedBehaviorSanitizer (clang, build-asan/)
#   make sanitize-ci   the same build, the suite without its slowest suites (what .ci/run adds to make test)
#   make fuzz          libFuzzer harnesses, FUZZ_SECONDS per target (the same build-asan/)
#   make bench-starts  fits from random starts on the bundled truth campaign
BUILD ?= build
JOBS  ?= $(shell nproc 2>/dev/null || echo 2)
DEBS  := cmake g++ make libeigen3-dev libceres-dev libsundials-dev nlohmann-json3-dev \
         libgtest-dev libbenchmark-dev python3-scipy python3-numpy \
         libopenmpi-dev openmpi-bin chromium python3-pil libboost-dev
# chromium, python3-pil: the HTML report's browser test (issue 12); the report's plotting
# library itself comes from the npm registry (.ci/install-js, pinned by report/js/package-lock.json).
# libboost-dev: odeint, the cycle benchmark's comparison stepper (issue 13).
# Only for `make sanitize` and `make fuzz`: clang and its libFuzzer.
FUZZ_DEBS := clang libfuzzer-14-dev
# One clang build with ASan + UBSan serves both (the libraries also carry the fuzzer's
# coverage instrumentation, which the tests do not use).
SAN_BUILD ?= build-asan
FUZZ_SECONDS ?= 60
STARTS ?= 500

.PHONY: all deps fuzz-deps configure build demo test sanitize sanitize-ci fuzz bench bench-fit bench-starts bench-diagnosis bench-diagnosis-null bench-mpi bench-cycle datasets clean

all: build

deps:
	@./.ci/install-deps $(DEBS)
	@./.ci/install-js

fuzz-deps: deps
	@./.ci/install-deps $(FUZZ_DEBS)

$(BUILD)/CMakeCache.txt: | deps
	cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=Release

configure: deps $(BUILD)/CMakeCache.txt

build: configure
	cmake --build $(BUILD) -j $(JOBS)

demo: build
	mkdir -p $(BUILD)/demo
	./$(BUILD)/flywheel simulate configs/d12_simple.json --step-deg 30
	./$(BUILD)/flywheel simulate configs/d12_simple.json --step-deg 5 --out $(BUILD)/demo/simulate --force --json > /dev/null
	./$(BUILD)/flywheel modal configs/d12_simple.json --out $(BUILD)/demo/modal.json --force
	./$(BUILD)/flywheel fit configs/fits/d12_testbed_simple.json --out $(BUILD)/demo/fit --report $(BUILD)/demo/fit.html --force
	# the gate that must fail (exit 1): its pass/fail table goes into the report
	./$(BUILD)/flywheel check configs/checks/d12_testbed_simple_fails.json --quiet --out $(BUILD)/demo/check; test $$? -eq 1
	./$(BUILD)/flywheel sensitivity configs/d12_simple.json --campaign datasets/d12_testbed/campaign.json \
	  --perturbation-study --top 10 --out $(BUILD)/demo/sensitivity
	./$(BUILD)/flywheel diagnose configs/diagnose/d12_testbed.json --out $(BUILD)/demo/diagnose
	./$(BUILD)/flywheel report $(BUILD)/demo/simulate.json $(BUILD)/demo/modal.json $(BUILD)/demo/fit/fit.json \
	  $(BUILD)/demo/check/check.json $(BUILD)/demo/sensitivity/sensitivity.json $(BUILD)/demo/diagnose/diagnosis.json --out $(BUILD)/demo/report.html --force
	@echo "demo outputs: $(BUILD)/demo/fit (fit.json, fit_parameters.csv, fit_points.csv, fit_traces.csv)," \
	  "$(BUILD)/demo/sensitivity (sensitivity.json, sensitivity_orders.csv)," \
	  "$(BUILD)/demo/diagnose (diagnosis.json, diagnosis_gap.csv, diagnosis_candidates.csv, diagnosis_steps.csv)," \
	  "$(BUILD)/demo/report.html (every result above as one HTML report)"

# --no-tests=error: a suite that discovers no test fails instead of passing on nothing.
test: build
	cd $(BUILD) && ctest --output-on-failure --no-tests=error -j $(JOBS)

$(SAN_BUILD)/CMakeCache.txt: | fuzz-deps
	CC=clang CXX=clang++ cmake -S . -B $(SAN_BUILD) -DCMAKE_BUILD_TYPE=RelWithDebInfo -DFLYWHEEL_FUZZ=ON

# ASan + UBSan, own build folder; any report aborts the test that triggered it. The MPI
# tests run with ASan and UBSan but no leak check: Open MPI keeps allocations from MPI_Init
# to exit inside plug-ins it has unloaded by then, whose frames LeakSanitizer cannot name
# (so tests/lsan.supp cannot match them); none is flywheel's.
sanitize: fuzz-deps $(SAN_BUILD)/CMakeCache.txt
	cmake --build $(SAN_BUILD) -j $(JOBS) --target flywheel flywheel_tests
	cd $(SAN_BUILD) && ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
	  LSAN_OPTIONS=suppressions=$(CURDIR)/tests/lsan.supp:print_suppressions=0 \
	  ctest --output-on-failure --no-tests=error -j $(JOBS) --timeout 3600 -E '^Mpi'
	cd $(SAN_BUILD) && ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
	  ctest --output-on-failure --no-tests=error -j $(JOBS) --timeout 3600 -R '^Mpi'

# What CI runs under the sanitizers: every test but those of the slowest suites, which
# take about 90 % of the sanitized suite's two core-hours (benchmarks/RESULTS.md, issue 16);
# a new suite is in by default. The MPI tests are among those left out.
SAN_CI_SKIP := ^(DiscreteSensitivity|SensitivityReport|FitCli|Determinism|SynthRegeneration|Periodic|PeriodicSensitivity|Mpi[A-Za-z]*|FixedStep|FitBlock|DiagnoseCli|CylindersTest|PressureMapping|Report|Diagnose|FitRecovery)[.]
sanitize-ci: fuzz-deps $(SAN_BUILD)/CMakeCache.txt
	cmake --build $(SAN_BUILD) -j $(JOBS) --target flywheel flywheel_tests
	cd $(SAN_BUILD) && ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
	  LSAN_OPTIONS=suppressions=$(CURDIR)/tests/lsan.supp:print_suppressions=0 \
	  ctest --output-on-failure --no-tests=error -j $(JOBS) --timeout 1500 -E '$(SAN_CI_SKIP)'

# libFuzzer harnesses (fuzz/), each run for FUZZ_SECONDS from its committed seed corpus
# (fuzz/corpus/<target>); new inputs go to $(SAN_BUILD)/corpus, crashes to $(SAN_BUILD)/crashes.
fuzz: fuzz-deps $(SAN_BUILD)/CMakeCache.txt
	cmake --build $(SAN_BUILD) -j $(JOBS) --target fuzz_targets
	FUZZ_JOBS=$(JOBS) ./fuzz/run_fuzz.sh $(SAN_BUILD) $(FUZZ_SECONDS)

# Regenerates every bundled data set (deterministic from the configs' seeds).
datasets: build
	./$(BUILD)/flywheel synth configs/synth/d12_testbed_table32.json --out datasets/d12_testbed --quiet
	./$(BUILD)/flywheel synth configs/synth/d12_testbed_misfire.json --out datasets/d12_testbed_misfire --quiet
	./$(BUILD)/flywheel synth configs/synth/d12_truck_mike_table33.json --out datasets/d12_truck_mike --quiet
	./$(BUILD)/flywheel synth configs/synth/d12_truck_moa_table33.json --out datasets/d12_truck_moa --quiet
	./$(BUILD)/flywheel synth configs/synth/d12_simple_truth.json --out datasets/d12_simple_truth --quiet
	./$(BUILD)/flywheel import --trace configs/operating_points/mwm6_1500rpm_full_load.json \
	  --engine configs/mwm6_mendes.json --out datasets/mendes2008/mwm6_1500rpm_full_load.json --force

bench: build
	./benchmarks/run_benchmarks.sh

# Calibration benchmarks (Jacobian, 10 x 20 fit, scaling, SciPy fit peer): about 5 minutes on 2 cores.
bench-fit: build
	./benchmarks/run_fit_benchmarks.sh

# Issue 13: forward cycles (RK4 / ABM4 / CVODES) against the SciPy peer at 1000/1500/1900 rpm,
# test bed and MOA, both sides per case in one run.
bench-cycle: build
	./benchmarks/run_cycle_benchmarks.sh

# STARTS fits from log-uniform random starts within the registry bounds (benchmarks/RESULTS.md).
bench-starts: build
	./benchmarks/run_random_starts.sh $(BUILD) $(STARTS)
# Blind diagnosis suite (issue 11): synthesise the withheld-effect campaigns of
# benchmarks/diagnosis/cases.json into $(BUILD)/bench-diagnosis/, diagnose each with the simple model,
# fit each truth for its own chi2, and write $(BUILD)/bench-diagnosis/summary.md. Needs flywheel diagnose.
bench-diagnosis: build
	BUILD=$(BUILD) ./benchmarks/diagnosis/run.sh
# Issue 11: the null p-values' KS check on 40 effect-free seeds (the suite runs 10 of them).
bench-diagnosis-null: build
	FLYWHEEL_NULL_SEEDS=40 ./$(BUILD)/flywheel_tests --gtest_filter=Diagnose.PValuesAreHonestUnderTheNull
# Issue 14: batch throughput and fit --distributed at 1, 2 and 3 ranks (benchmarks/RESULTS.md).
bench-mpi: build
	./benchmarks/run_mpi_benchmarks.sh $(BUILD)

clean:
	rm -rf $(BUILD) $(SAN_BUILD)
