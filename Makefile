# The commands a person types. Everything installs into .venv from nothing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Installed first so the package's torch requirement is already met (a bare `torch` may pull a CUDA build).
TORCH ?= torch==2.13.0
STAMP := $(VENV)/.installed
# One torch thread per process: fastest on 2 cores, where more threads fight numpy and each other
# (measured in docs/misc/benchmarks.md).
export OMP_NUM_THREADS ?= 1

.PHONY: install test test-fast test-min train bench lint type tensorboard clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install "$(TORCH)"
	$(PY) -m pip install -e ".[dev,zoo,mujoco,metaworld]"
	touch $(STAMP)

install: $(STAMP)

# The whole suite (CI runs it); test-fast leaves out what is marked slow (subprocesses, torchrun, rl_zoo3
# runs, stored-data reruns): the loop to run while working, under 2 minutes on 2 cores. Both spread the
# tests over TEST_WORKERS processes (pytest-xdist; 0 runs them in this one), one per core of CI's machine:
# many tests wait on a subprocess or on one single-threaded core, so two workers finish sooner than one
# (measured in docs/guide/reliability.md). More workers than cores only fight each other.
TEST_WORKERS ?= 2
test: $(STAMP)
	$(PY) -m pytest tests -n $(TEST_WORKERS) --durations=15

test-fast: $(STAMP)
	$(PY) -m pytest tests -n $(TEST_WORKERS) -m "not slow"

# The fast tier on the lowest versions pyproject.toml declares (.ci/min_versions.py pins them), in its own
# venv, with the same TORCH: the declared bounds are the tested ones (the slow tier runs on the current ones).
VENV_MIN ?= .venv-min
test-min:
	rm -rf $(VENV_MIN)
	$(PYTHON) -m venv $(VENV_MIN)
	$(VENV_MIN)/bin/python -m pip install --upgrade pip
	$(VENV_MIN)/bin/python -m pip install "$(TORCH)"
	$(PYTHON) .ci/min_versions.py > $(VENV_MIN)/constraints.txt
	$(VENV_MIN)/bin/python -m pip install -e ".[dev,zoo,mujoco,metaworld]" -c $(VENV_MIN)/constraints.txt
	$(VENV_MIN)/bin/python -m pytest tests -m "not slow"

train: $(STAMP)
	$(PY) -m carml_tools.train

bench: $(STAMP)
	$(PY) benchmarks/env_speed.py
	$(PY) benchmarks/meta_iteration.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# mypy as SB3 runs it (pyproject.toml's [tool.mypy]) over the four packages.
type: $(STAMP)
	$(VENV)/bin/mypy sb3_maml carml_envs meta_rl_envs carml_tools

tensorboard: $(STAMP)
	$(VENV)/bin/tensorboard --logdir runs

clean:
	rm -rf $(VENV) $(VENV_MIN) build *.egg-info

# The paper's experiments, one command each (rl_zoo3 layout: logs/$(EXP)/<algo>/CarmlNav-v0_<n>/, TensorBoard
# in runs/$(EXP)/): make reproduce EXP=td3_exp1 (td3_exp1..3, maml_exp1..3; td3, maml, pretrained, ppo: our
# recommended). TD3 runs on stock rl_zoo3; the others through carml_tools.zoo, which registers MAML and batches
# CarmlNav envs. Extra rl_zoo3 flags: ZOO_FLAGS=...
EXP ?= td3_exp1
SEED ?= 0
ZOO_FLAGS ?=
# A recipe declares what make reads of it under a top-level `recipe:` key (rl_zoo3 reads only the env's):
# `algo:` rl_zoo3's algorithm name where the recipe's first word is not it, `init:` the agent it starts from
# (rl_zoo3's -i; INIT=... overrides it) and `ship:` where make ship puts its run (<algo>/<env>_<n> under
# trained_agents/).
recipe_key = $(shell sed -n '/^recipe:/,/^[^ #]/s/^  $(1): *//p' zoo_hparams/$(EXP).yml 2>/dev/null)
INIT ?=
RECIPE_INIT = $(call recipe_key,init)
# RESUME=logs/<EXP>/<algo>/<env>_<n>/rl_model_N_steps.zip continues that run to the recipe's budget (a
# checkpoint of ZOO_FLAGS="--save-freq N"; MAML and ProMP continue exactly), in place of the recipe's init.
RESUME ?=
ZOO_INIT = $(if $(RESUME),--resume $(RESUME),$(if $(RECIPE_INIT),-i $(or $(INIT),$(RECIPE_INIT))))
# RANKS=2 trains MAML, ProMP or the pretrained baseline data-parallel under torchrun, one thread per rank:
# the same run as one rank, bit for bit (docs/guide/data_parallel.md), faster where sampling dominates
# (HalfCheetahVel: 1.47x on 2 ranks); rank 0 alone writes logs/, runs/ and checkpoints. RESUME= works at
# any RANKS, whatever the checkpoint's.
RANKS ?= 1
ZOO_RANKS = $(if $(filter-out 1,$(RANKS)),-m torch.distributed.run --standalone --nproc_per_node=$(RANKS))
# The algorithm is the recipe name's first word (td3_exp1: td3) unless the recipe declares it (`algo:`).
EXP_ALGO = $(or $(call recipe_key,algo),$(firstword $(subst _, ,$(EXP))))
# The env is the YAML's top-level key (rl_zoo3's format): CarmlNav from carml_envs, the standard meta-RL
# benchmarks (maml_navigation2d, maml_halfcheetah_vel, ..., maml_ml1_reach) from meta_rl_envs.
EXP_ENV = $(shell sed -n 's/^\([A-Za-z][A-Za-z0-9_-]*-v[0-9][0-9]*\):.*/\1/p' zoo_hparams/$(EXP).yml | head -n 1)
EXP_PACKAGES = $(if $(filter CarmlNav%,$(EXP_ENV)),carml_envs,meta_rl_envs)
ZOO_TRAIN = $(if $(filter td3,$(EXP_ALGO)),-m rl_zoo3.train,-m carml_tools.zoo train)
# No periodic EvalCallback: for MAML it would score the unadapted meta-policy ~10 times per meta-iteration,
# and stock rl_zoo3 2.9 builds its evaluation env without the YAML's env_kwargs (carml_tools.zoo mends that,
# see _eval_env_gets_yaml_env_kwargs), so for TD3 it scores the wrong observation. Every agent is scored
# on held-out layouts by `make evaluate` instead; the shipped zip is the run's final model.
ZOO_EVAL = --eval-freq -1
# Every trained CarmlNav model under logs/ (the hidden-task families too) unless MODELS=... is given.
MODELS ?= $(wildcard logs/*/*/CarmlNav*-v0_*/CarmlNav*-v0.zip)

# The curve make ship writes beside the zip: CarmlNav's training success and, on a standard benchmark,
# PEARL's training return (carml_tools.figures; such a PEARL run ships from one sitting), a meta-algorithm's
# returns before and after adaptation (carml_tools.benchmark_curves), joined with the parts of a
# run split across sittings that checkpoints/$(EXP)/ carries (docs/guide/meta_rl_benchmarks.md).
# The last sitting is the newest event file of the TensorBoard run (a run resumed on the same machine goes
# on in the same folder); their names begin with the unix time they were opened, so ls's name order is
# their time order (mtimes are not: a copy resets them).
SHIP_CURVE = $(if $(filter carml_envs,$(EXP_PACKAGES)),-m carml_tools.figures --export-curve $$tb,$(if $(filter pearl,$(EXP_ALGO)),-m carml_tools.figures --curve-tag rollout/ep_rew_mean --export-curve $$tb,-m carml_tools.benchmark_curves export $(sort $(wildcard checkpoints/$(EXP)/part*.csv)) $$(ls $$tb/events.out.tfevents.* | tail -n 1)))

.PHONY: check-exp reproduce evaluate figures ship

# Checked before $(STAMP) so that a wrong EXP fails at once, before any install; with RANKS > 1 after it,
# since the meta-algorithms that train data-parallel are read from sb3_maml's registry (carml_tools.zoo).
check-exp: $(if $(filter-out 1,$(RANKS)),$(STAMP))
	@test -f zoo_hparams/$(EXP).yml || { echo "no zoo_hparams/$(EXP).yml; EXP is one of: $(basename $(notdir $(wildcard zoo_hparams/*.yml)))"; exit 2; }
	@case "$(RANKS)" in 1) ;; [2-9]|[1-9][0-9]) algos="$$($(PY) -m carml_tools.zoo algorithms)" && \
		case " $$algos " in *" $(EXP_ALGO) "*) ;; *) echo "RANKS=$(RANKS): only the meta-algorithms ($$algos) train data-parallel; $(EXP) is $(EXP_ALGO)"; exit 2 ;; esac ;; \
		*) echo "RANKS must be a number of processes (1 to 99); got '$(RANKS)'"; exit 2 ;; esac

reproduce: check-exp $(STAMP)
	$(PY) $(ZOO_RANKS) $(ZOO_TRAIN) --algo $(EXP_ALGO) --env $(EXP_ENV) --gym-packages $(EXP_PACKAGES) \
		--conf-file zoo_hparams/$(EXP).yml -f logs/$(EXP) -tb runs/$(EXP) --seed $(SEED) --num-threads 1 $(ZOO_EVAL) $(ZOO_INIT) $(ZOO_FLAGS)

evaluate: $(STAMP)
	@test -n "$(MODELS)" || { echo "no model under logs/; run make reproduce first or pass MODELS=path.zip"; exit 2; }
	$(PY) -m carml_tools.evaluate $(MODELS) --out results/evaluation

figures: $(STAMP)
	$(PY) -m carml_tools.figures --runs runs --out docs/figures $(if $(MODELS),--model $(MODELS))

# Copy the latest run of EXP (its final zip, for off-policy algorithms without the critics' weights, see
# carml_tools.zoo.strip_for_acting; rl_zoo3's config.yml / args.yml; its latest TensorBoard run's training
# success as curve.csv, which carml_tools.figures --compare draws; no logs) to the recipe's
# `ship:` folder under trained_agents/, the layout `enjoy -f trained_agents --exp-id N` reads. Only recipes
# that declare one ship; the copy is built beside the folder and moved in, so a failure keeps the old one.
SHIP_DIR = trained_agents/$(call recipe_key,ship)
ship: check-exp
	@test -n "$(call recipe_key,ship)" || { echo "zoo_hparams/$(EXP).yml declares no ship folder (recipe: ship: <algo>/<env>_<n>)"; exit 2; }; \
	run=$$(ls -d logs/$(EXP)/$(EXP_ALGO)/$(EXP_ENV)_* 2>/dev/null | sort -V | tail -n 1); \
	test -f "$$run/$(EXP_ENV).zip" || { echo "no finished run under logs/$(EXP)/$(EXP_ALGO)/; run make reproduce EXP=$(EXP) first"; exit 2; }; \
	tmp=$(SHIP_DIR).new && rm -rf $$tmp && mkdir -p $$tmp/$(EXP_ENV) && \
	$(PY) -c "from carml_tools.zoo import strip_for_acting; strip_for_acting('$(EXP_ALGO)', '$$run/$(EXP_ENV).zip', '$$tmp/$(EXP_ENV).zip')" && \
	cp $$run/$(EXP_ENV)/config.yml $$run/$(EXP_ENV)/args.yml $$tmp/$(EXP_ENV)/ && \
	tb=$$(ls -d runs/$(EXP)/$(EXP_ENV)/*_* 2>/dev/null | sort -V | tail -n 1) && \
	if test -n "$$tb"; then $(PY) $(SHIP_CURVE) $$tmp/$(EXP_ENV)/curve.csv; \
	else echo "no TensorBoard run under runs/$(EXP)/$(EXP_ENV)/: shipped without curve.csv"; fi && \
	rm -rf $(SHIP_DIR) && mv $$tmp $(SHIP_DIR) && echo "shipped $$run -> $(SHIP_DIR)"

# The documentation site (Sphinx + MyST, docs/), offline, warnings as errors: a broken page or reference fails.
DOCS_STAMP := $(VENV)/.docs-installed
$(DOCS_STAMP): $(STAMP)
	$(PY) -m pip install -e ".[docs]"
	touch $(DOCS_STAMP)

.PHONY: doc
doc: $(DOCS_STAMP)
	$(VENV)/bin/sphinx-build -W --keep-going -q -b html docs docs/_build/html
