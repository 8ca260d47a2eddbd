# make run   — set up .venv if missing, then the main job (launch/rlhf.py, the report's headline experiment)
# make test  — set up .venv if missing, then the whole test suite (what CI runs)
# make test-fast — the fast tier, before every commit: no end-to-end jobs, servers or clusters (-m "not slow")
# make bench — the simulator benchmark (benchmarks/bench_sim.py); the others are benchmarks/bench_*.py
# make table2 — the report's Table 2 replicated over seeds, then its tables and figures (launch/report.py)
# make leaderboard — the benchmark suite's methods on its tiers over seeds, then the leaderboard (docs/suite.md)
VENV ?= .venv
PY := $(VENV)/bin/python
ARGS ?=

.PHONY: run test test-fast bench setup table2 leaderboard

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and pinned: a local CPU build; an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $@

run: setup
	$(PY) launch/rlhf.py $(ARGS)

# A process per core, each test file in one of them (--dist loadfile: a file's Slurm or server starts once).
XDIST ?= -n auto --dist loadfile

test: setup
	$(PY) -m pytest -q $(XDIST) $(ARGS)

test-fast: setup
	$(PY) -m pytest -q -m "not slow" $(XDIST) $(ARGS)

bench: setup
	$(PY) benchmarks/bench_sim.py $(ARGS)

# make table2 SEEDS=0,1,2,3,4 LAUNCHER=workstation|slurm ARGS="threads=1 hydra.launcher.n_jobs=2"
# Two sweeps, forward RL (launch/train.py) and the RLHF rows (launch/rlhf.py), each with an MLflow parent run;
# ARGS go to both, TRAIN_ARGS / RLHF_ARGS to one (a reduced budget: TRAIN_ARGS=train.total_episodes=4000
# RLHF_ARGS="rlhf.policy_episodes=100 final_train.total_episodes=2000"). One folder holds the sweeps and report/.
SEEDS ?= 0,1,2
LAUNCHER ?= workstation
TABLE2_DIR := $(or $(TABLE2),outputs/table2/$(shell date +%Y-%m-%d_%H-%M-%S))

table2: setup
	$(PY) launch/train.py -m +experiment=forward_rl seed=$(SEEDS) hydra/launcher=$(LAUNCHER) hydra.sweep.dir=$(TABLE2_DIR)/forward_rl $(ARGS) $(TRAIN_ARGS)
	$(PY) launch/rlhf.py -m +experiment=table2 seed=$(SEEDS) hydra/launcher=$(LAUNCHER) hydra.sweep.dir=$(TABLE2_DIR)/rlhf $(ARGS) $(RLHF_ARGS)
	$(PY) launch/report.py --parent $(TABLE2_DIR)/forward_rl --parent $(TABLE2_DIR)/rlhf --out $(TABLE2_DIR)/report

# make leaderboard SEEDS=0,1,2,3,4 WIDE_SEEDS=0,1,2 LAUNCHER=workstation ARGS="threads=1 hydra.launcher.n_jobs=2"
# The benchmark suite's methods on its tiers (docs/suite.md): forward RL on θ* (launch/train.py), RLHF with the
# linear reward (random queries, and QUERY: the reward study shows no strategy beating random queries with it,
# docs/results/label-efficiency.md), the CNN reward taught by θ* and by the person-like teacher; TIERS with SEEDS,
# the wide tier with WIDE_SEEDS; then the leaderboard of all six sweeps (launch/report.py --leaderboard).
TIERS ?= report,layouts,friction
WIDE_SEEDS ?= 0,1,2
QUERY ?= disagreement
LEADERBOARD_DIR := $(or $(LEADERBOARD),outputs/leaderboard/$(shell date +%Y-%m-%d_%H-%M-%S))

leaderboard: setup
	$(PY) launch/train.py -m +experiment=general +suite=$(TIERS) seed=$(SEEDS) hydra/launcher=$(LAUNCHER) hydra.sweep.dir=$(LEADERBOARD_DIR)/forward_rl $(ARGS)
	$(PY) launch/rlhf.py -m +experiment=general query=random,$(QUERY) +suite=$(TIERS) seed=$(SEEDS) hydra/launcher=$(LAUNCHER) hydra.sweep.dir=$(LEADERBOARD_DIR)/linear $(ARGS)
	$(PY) launch/rlhf.py -m +experiment=general_cnn,person_cnn +suite=$(TIERS) seed=$(SEEDS) hydra/launcher=$(LAUNCHER) hydra.sweep.dir=$(LEADERBOARD_DIR)/cnn $(ARGS)
	$(PY) launch/train.py -m +experiment=general +suite=wide seed=$(WIDE_SEEDS) hydra/launcher=$(LAUNCHER) hydra.sweep.dir=$(LEADERBOARD_DIR)/forward_rl_wide $(ARGS)
	$(PY) launch/rlhf.py -m +experiment=general query=random,$(QUERY) +suite=wide seed=$(WIDE_SEEDS) hydra/launcher=$(LAUNCHER) hydra.sweep.dir=$(LEADERBOARD_DIR)/linear_wide $(ARGS)
	$(PY) launch/rlhf.py -m +experiment=general_cnn,person_cnn +suite=wide seed=$(WIDE_SEEDS) hydra/launcher=$(LAUNCHER) hydra.sweep.dir=$(LEADERBOARD_DIR)/cnn_wide $(ARGS)
	$(PY) launch/report.py --leaderboard $(foreach s,forward_rl linear cnn forward_rl_wide linear_wide cnn_wide,--parent $(LEADERBOARD_DIR)/$(s)) --out $(LEADERBOARD_DIR)/report
