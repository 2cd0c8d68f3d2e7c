# MEMBOT: `make demo` installs (if needed) and runs the pipeline at small scale; `make test` runs the tests.
SHELL := /bin/bash
PYTHON312 ?= $(shell for p in $$HOME/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do \
                 [ -x "$$p" ] && echo "$$p" && break; done)
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.membot-installed

.PHONY: install system-packages demo test test-slow lint bench bench-collect bench-render bench-pixels bench-train bench-eval bench-eval-robosuite bench-eval-robosuite-partial30 bench-robomimic bench-finetune bench-membot-train bench-backends bench-gpu finetune-curves finetune-curves-long finetune-curves-p1 results-demo results-offline results-offline-methods results-standard results-paper results-memoryless-validation results-tuned results-tuned-tcp results-tuned-tcp-gru results-tuned-tcp-gru-val3 results-expert-margins results-new-tasks robomimic-data results-robomimic results-tuned-robomimic results-tuned-square results-tuned-square-dart results-tuned-square-dart3 results-tuned-square-clean3 results-tuned-square-matrix3 results-tuned-lift-matrix3 results-tuned-lift-matrix3-acting results-tuned-lift-matrix3-prev results-tuned-lift-matrix3-1000-x5 results-tuned-lift-matrix3-1000-x5-val3 results-tuned-lift-matrix3-1000-x5-memoryless results-tuned-lift-matrix3-1000-x5-framestack results-tuned-lift-matrix3-1000-x5-partial30 results-tuned-square-matrix3-1000 results-tuned-square-matrix3-1000-x5 results-tuned-square-matrix3-1000-x5-memoryless results-tuned-square-matrix3-1000-x5-framestack results-tuned-square-matrix3-1000-x5-val3 results-tuned-square-matrix3-1000-x5-partial30 results-outage-lengths results-tuned-square-matrix-encoder results-tuned-square-matrix-memoryless results-tuned-can-matrix3 results-tuned-can-matrix3-prev results-tuned-can-matrix3-partial30 results-tuned-can-matrix-memoryless results-tuned-can-matrix-encoder robomimic-data-matrix results-square-grasp results-square-clean-sample results-tuned-can-long results-tuned-can-sample results-tuned-can-val2 results-tuned-can-gmm results-can-p-curve results-can-p-curve-sample results-transfer results-transfer-steps results-transfer-belief-seeds results-transfer-online results-transfer-online-memoryless results-transfer-online-p1 results-transfer-online-wider10 results-transfer-tcp5 results-transfer-wide15 results-transfer-wider10 results-transfer-no-prev14 results-transfer-wide36 results-transfer-wide36-seeds results-transfer-robomimic3 results-transfer-metaworld5 results-transfer-metaworld5-no-prev results-transfer-both8 results-transfer-robomimic3-no-prev results-transfer-both8-no-prev results-pixels results-pixels-no-prev results-pixels-steps results-pixels-steps-seed1001 results-pixels-steps-seed1002 results-pixels-seeds results-pixels-act results-robomimic-pixels readme render-targets collect-metaworld eval-dropout \
	convert-robomimic record-robosuite finetune clean

install: $(STAMP) system-packages

# FFmpeg's shared libraries: LeRobot probes its video decoder (torchcodec) on every command and prints a long
# traceback where they are missing. Installed from Debian/Ubuntu's archive when run as root; otherwise it says how.
system-packages:
	@if /sbin/ldconfig -p 2>/dev/null | grep -q 'libavformat\.so\.'; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing FFmpeg's shared libraries (apt-get install ffmpeg) for LeRobot's video decoder"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends ffmpeg >/dev/null; \
	else \
	  echo "note: FFmpeg's shared libraries are missing; LeRobot will print a torchcodec traceback and fall back to pyav"; \
	  echo "      (harmless for state-only data). Install them with: sudo apt-get install ffmpeg"; \
	fi

$(STAMP): pyproject.toml policies/pyproject.toml envs/pyproject.toml requirements/constraints.txt
	@if [ -z "$(PYTHON312)" ]; then echo "python3.12 not found (pyenv: pyenv install 3.12); set PYTHON312=/path/to/python3.12"; exit 1; fi
	@[ -x $(PY) ] || $(PYTHON312) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet -c requirements/constraints.txt -e ".[dev,ray]" -e policies/ -e envs/
	@# robosuite pins mink==0.0.5, which declares numpy<2 (lerobot needs numpy>=2): install both without deps.
	$(PIP) install --quiet --no-deps robosuite==1.5.2 mink==0.0.5
	@# robosuite's one-time macro setup (it warns on every import until this file exists)
	@site=$$($(PY) -c "import importlib.util, pathlib; print(pathlib.Path(importlib.util.find_spec('robosuite').origin).parent)"); \
	  [ -f "$$site/macros_private.py" ] || $(PY) "$$site/scripts/setup_macros.py"
	@touch $@

DEMO_OUT := outputs/demo

# collect demos of two tasks -> pretrain MEMBOT and a memoryless policy (fast in-memory path) -> dropout sweep at
# p = 0.5, 0.75, 1.0 -> success table with Wilson intervals and a plot; about 2 minutes on 2 cores after install
demo: install
	$(VENV)/bin/membot eval-dropout --preset=demo --output_dir=$(DEMO_OUT) --work_dir=$(DEMO_OUT)/work

# Every committed results folder, reproduced by name (each records its command, scale, seeds, machine, wall time)
PAPER_ROWS := [membot_ssm,membot_lstm_full,membot_lstm_partial10,membot_lstm_norecon,memoryless_encoder,memoryless]

# results/demo: the demo's sweep, from scratch (about 2 minutes)
results-demo: install
	rm -rf outputs/results_demo
	$(VENV)/bin/membot eval-dropout --preset=demo --output_dir=results/demo --work_dir=outputs/results_demo

# results/eval_offline: membot eval-offline (action error on recorded demos the checkpoints never saw) beside the
# simulator's success, for the demo's two checkpoints (a few minutes)
results-offline: install
	rm -rf outputs/results_offline
	$(PY) scripts/offline_vs_sim.py

# results/eval_offline_methods: the same for six of the sweep's methods on the demo's tasks and demos (the demo's
# two, MEMBOT-LSTM with the full history, MEMBOT-GRU, a 4-frame stack, the memoryless policy without an encoder):
# does the error order every pair of methods the simulator separates as the simulator does? (about 15 min of 2 cores)
results-offline-methods: install
	rm -rf outputs/results_offline_methods
	$(PY) scripts/offline_vs_sim.py --out results/eval_offline_methods --work outputs/results_offline_methods \
	  --methods membot_lstm_partial10 memoryless_encoder membot_lstm_full membot_gru framestack4 memoryless \
	  --make-target results-offline-methods

# results/eval_dropout/standard: 5 tasks, 9 methods, iid + burst, 3 seeds (hours on 2 cores; its summary.json has no
# wall time: the run predates recording it)
results-standard: install
	$(VENV)/bin/membot eval-dropout --preset=cpu --protocol=standard

# results/eval_dropout/paper: the paper's six rows under its protocol (50-step episodes), iid, 3,000 steps
results-paper: install
	$(VENV)/bin/membot eval-dropout --preset=cpu --protocol=paper --methods='$(PAPER_ROWS)' --modes=[iid] \
	  --train_steps=3000

# results/memoryless_validation: why the plain memoryless row fails drawer-close at p = 1.0 (validation split)
results-memoryless-validation: install
	$(VENV)/bin/membot eval-dropout --preset=cpu --split=validation \
	  --methods='[memoryless,memoryless_clean,memoryless_encoder]' --modes=[iid] --obs_probs='[0.5,1.0]' --seeds=[0] \
	  --episodes=20 --output_dir=results/memoryless_validation --work_dir=outputs/exp_memoryless/work

# results/eval_dropout/tuned: every method's training settings chosen on the validation split among the same
# candidates, then 100 test episodes a cell at p = 0.5 (iid, burst) and 1.0, with the per-task targets (targets.md);
# one training seed, as committed (the tuning's default now trains three: results-tuned-tcp)
results-tuned: install
	$(VENV)/bin/membot tune-dropout --train_seeds=[1000]

# results/eval_dropout/tuned_tcp: the same tuning on demos whose reach expert steers the TCP (what reach's success
# measures) onto the goal instead of the hand 4.5 cm above it (membot/experts/metaworld.py); every other task's demos
# are the same as results-tuned's. Each chosen setting is trained with training seeds 1000, 1001 and 1002 for the test
# split, whose cells pool the three (300 episodes a cell)
results-tuned-tcp: install
	$(VENV)/bin/membot tune-dropout --expert_aim=tcp --output_dir=results/eval_dropout/tuned_tcp

# results/eval_dropout/tuned_tcp_gru: MEMBOT-GRU (Full) on the same TCP demos, seeds and test split as
# results-tuned-tcp, where MEMBOT-LSTM (Partial-10) kept 0.697 of push under bursts. The GRU was the variant that
# held bursts best on push in the validation diagnostic of docs/evaluation-notes.md (85% against 77%, 60 episodes
# each); it gets the candidate the tuning chose for Partial-10 (one candidate: its validation cells are scored, not
# used to choose)
results-tuned-tcp-gru: install
	$(VENV)/bin/membot tune-dropout --expert_aim=tcp --methods='[membot_gru]' --candidates='[bounded_wide_mask_no_prev]' \
	  --output_dir=results/eval_dropout/tuned_tcp_gru

# results/eval_dropout/tuned_tcp_gru_val3: MEMBOT-GRU (Full) with that candidate and with twice its steps
# (bounded_wide_mask_no_prev_x2), all three training seeds scoring them on the validation positions (pooled), the
# same test cells. Same work dir: tuned_tcp_gru's runs and cells are reused
results-tuned-tcp-gru-val3: install
	$(VENV)/bin/membot tune-dropout --expert_aim=tcp --methods='[membot_gru]' \
	  --candidates='[bounded_wide_mask_no_prev,bounded_wide_mask_no_prev_x2]' --validation_train_seeds=3 \
	  --output_dir=results/eval_dropout/tuned_tcp_gru_val3

# results/expert_margins.{json,md}: how far inside reach's success radius the experts finish, per aim (seconds)
results-expert-margins: install
	$(PY) scripts/expert_margins.py --episodes 50

# results/eval_dropout/new_tasks: the same pipeline, untuned (the cpu preset's settings), on four MT1 tasks outside
# the five: 2 seeds x 25 test episodes a cell at p = 0.5 (iid, burst) and 1.0
NEW_TASKS = [button-press-topdown-v3,coffee-button-v3,window-open-v3,faucet-open-v3]
TUNE_ROWS = [membot_lstm_partial10,memoryless,memoryless_clean,memoryless_encoder,framestack4]
results-new-tasks: install
	$(VENV)/bin/membot eval-dropout --preset=cpu --tasks='$(NEW_TASKS)' --methods='$(TUNE_ROWS)' --modes='[iid,burst]' \
	  --obs_probs='[0.5,1.0]' --burst_obs_probs='[0.5,1.0]' --seeds='[0,1]' --episodes=25 \
	  --dataset_repo_id=local/metaworld_standard_new4 --output_dir=results/eval_dropout/new_tasks \
	  --work_dir=outputs/eval_dropout/new_tasks

# the tuning candidate the committed transfer results were made with (make results-tuned chose it before the
# candidate without a_{t-1} existed); TRANSFER_CANDIDATE= takes make results-tuned's current choice
TRANSFER_CANDIDATE ?= bounded_wide_mask
TRANSFER := $(PY) scripts/transfer.py $(if $(TRANSFER_CANDIDATE),--candidate $(TRANSFER_CANDIDATE))
TRANSFER_HELD_OUT := button-press-topdown-v3 coffee-button-v3 window-open-v3 faucet-open-v3
TRANSFER_WIDER := door-close-v3 drawer-open-v3 window-close-v3 button-press-v3 coffee-push-v3 faucet-close-v3 \
	lever-pull-v3 reach-wall-v3 dial-turn-v3 sweep-into-v3

# results/transfer: make results-tuned's MEMBOT-LSTM belief, frozen, with a new head trained on N demos of four
# held-out tasks (make results-new-tasks' dataset), against the same architecture and a memoryless MLP from scratch
results-transfer: install
	$(TRANSFER)

# results/transfer_steps: the same, with each run's steps chosen on the validation split (positions and masks of
# MT1 seed 2000 + s, 10 episodes at each p) among the checkpoints at 125, 250, 500 and 1000 steps of one run, the same
# grid for every variant, and each run's 1000-step checkpoint tested too; transfer_unmapped (an ablation of the
# first measurement) left out, for CPU time (about 80 min of 2 cores)
results-transfer-steps: install
	$(TRANSFER) --variants transfer transfer_finetune scratch memoryless --steps-grid 125 250 500 1000

# results/transfer_belief_seeds: how much make results-transfer's ratios owe to one pretraining run. The belief's
# recipe pretrained with training seeds 1001 and 1002 (make results-tuned's own is 1000: make results-transfer), each
# adapted frozen + map, beside the from-scratch MEMBOT trained on the same machine; N up to 10 (where scratch reaches
# its plateau on every task in make results-transfer), for CPU time
results-transfer-belief-seeds: install
	$(TRANSFER) --variants scratch --belief-seeds 1001 1002 --demos 1 3 10 --out results/transfer_belief_seeds

# results/transfer_online: online adaptation. make results-transfer's offline starts at 3 demos (the frozen belief
# with a new head, and the same architecture from scratch), and the belief with a head made online, finetuned by
# recurrent SAC (membot finetune) for 5,000 env steps at p = 0.5 on the four held-out tasks, 3 seeds: scratch and
# the new head on every task (35-45 min of 2 cores a task on an idle machine), the frozen offline start on
# coffee-button only, for CPU time
results-transfer-online: install
	$(PY) scripts/transfer_online.py --transfer-tasks coffee-button-v3 $(if $(TRANSFER_CANDIDATE),--candidate $(TRANSFER_CANDIDATE))

# results/transfer_online_memoryless: the issue's memoryless row online, at p = 0.5 and 1.0. make results-transfer's
# offline memoryless start (memoryless_encoder, 3 demos) finetuned the same way, every part trained; it needs no belief.
# About 20 min of 2 cores for each p
results-transfer-online-memoryless: install
	for p in 0.5 1.0; do $(PY) scripts/transfer_online.py --variants memoryless --p $$p \
	  --out results/transfer_online_memoryless/p$$p --make-target results-transfer-online-memoryless \
	  $(if $(TRANSFER_CANDIDATE),--candidate $(TRANSFER_CANDIDATE)) || exit 1; done

# results/transfer_online_p1.0: make results-transfer-online's scratch and new_head starts at p = 1.0 (nothing drops),
# the issue's second p, with the same schedule, seeds and test episodes. About 100 min of 2 cores from a fresh clone
# (the belief, the held-out demos and the offline starts made first, about 5 min), less where outputs/transfer has them
results-transfer-online-p1: install
	$(PY) scripts/transfer_online.py --variants scratch new_head --p 1.0 --out results/transfer_online_p1.0 \
	  --make-target results-transfer-online-p1 $(if $(TRANSFER_CANDIDATE),--candidate $(TRANSFER_CANDIDATE))

# results/transfer_online_wider10: make results-transfer-online's scratch and new_head starts at p = 0.5 on the ten
# wider held-out tasks of make results-transfer-wider10, training seed 0 only (one pass, about 80 min of 2 cores with
# the offline starts made first). The target still counts on the first four; these tasks say
# how far the new head's online gain reaches beyond them
results-transfer-online-wider10: install
	$(PY) scripts/transfer_online.py --variants scratch new_head --tasks $(TRANSFER_WIDER) --seeds 0 \
	  --out results/transfer_online_wider10 --make-target results-transfer-online-wider10 \
	  $(if $(TRANSFER_CANDIDATE),--candidate $(TRANSFER_CANDIDATE))

# results/transfer_tcp5: the same, from make results-tuned-tcp's MEMBOT-LSTM belief at the settings its validation
# split chose (five tasks, reach demos steering the TCP); its from-scratch rows take those settings too. The target's
# variant only, beside the two from-scratch rows, for CPU time
results-transfer-tcp5: install
	$(PY) scripts/transfer.py --belief tcp5 --variants transfer scratch memoryless

# results/transfer_wide15: the same, from a belief pretrained by the same recipe on fifteen tasks (the five and ten
# more, collected and trained here when missing: about 7 min); the from-scratch rows are make results-transfer's
results-transfer-wide15: install
	$(TRANSFER) --belief wide15

# results/transfer_wider10: make results-transfer's five-task belief on ten more held-out tasks, the ten the wide15
# belief adds (siblings of the five and others; 60 demos each, collected when missing), frozen + map against scratch
# and memoryless at 1,000 steps, the count validation favours pooled over make results-transfer-steps' runs
results-transfer-wider10: install
	$(TRANSFER) --tasks $(TRANSFER_WIDER) --variants transfer scratch memoryless --out results/transfer_wider10

# results/transfer_no_prev14: the five-task belief at the settings make results-tuned's validation split now chooses
# for it (bounded_wide_mask_no_prev: no a_{t-1} into the observer; its checkpoint is that tuning run's), frozen + map
# against scratch (the same settings) at 1,000 steps on all fourteen held-out tasks (the memoryless policy takes no
# a_{t-1} under either candidate: its rows are make results-transfer's and make results-transfer-wider10's)
results-transfer-no-prev14: install
	$(PY) scripts/transfer.py --candidate bounded_wide_mask_no_prev --tasks $(TRANSFER_HELD_OUT) $(TRANSFER_WIDER) \
	  --variants transfer scratch --out results/transfer_no_prev14

# results/transfer_wide36: the same recipe pretrained on every MetaWorld task (MT50) but the fourteen held out, 36 tasks
# with the five among them (their demos collected, 5 min, and the belief trained, 10 min, when missing), adapted
# frozen + map on the fourteen beside results/transfer_no_prev14's from-scratch rows (the same work folder)
results-transfer-wide36: install
	$(PY) scripts/transfer.py --belief wide36 --candidate bounded_wide_mask_no_prev --tasks $(TRANSFER_HELD_OUT) \
	  $(TRANSFER_WIDER) --variants transfer scratch

# results/transfer_wide36_seeds: the same 36-task recipe pretrained with training seed 1001, adapted the same way on
# the fourteen (variant transfer_b1001), beside the same from-scratch runs: how much the 36-task figure owes to one
# pretraining run
results-transfer-wide36-seeds: install
	$(PY) scripts/transfer.py --belief wide36 --candidate bounded_wide_mask_no_prev --tasks $(TRANSFER_HELD_OUT) \
	  $(TRANSFER_WIDER) --variants scratch --belief-seeds 1001 --out results/transfer_wide36_seeds

# results/transfer_robomimic3: cross-source. A belief pretrained by the same recipe on robosuite only (Lift,
# PickPlaceCan, NutAssemblySquare, one source each, through membot combine: make results-robomimic's datasets),
# adapted to the four MetaWorld held-out tasks as a new source; the from-scratch rows are make results-transfer's
results-transfer-robomimic3: install
	$(TRANSFER) --belief robomimic3

# results/transfer_metaworld5: cross-source the other way, the five MetaWorld tasks' belief adapted to robosuite Lift
# (make results-robomimic's Lift demos), 10 test episodes a cell per seed (a robosuite episode costs seconds here)
results-transfer-metaworld5: install
	$(TRANSFER) --belief metaworld5 --episodes 10

# results/transfer_metaworld5_no_prev: the same with no a_{t-1} into the observer (bounded_wide_mask_no_prev, the
# settings the robosuite tunings train with), belief and from-scratch rows alike: whether the from-scratch row's fall
# from 10 to 30 demos is the previous-action lag make results-transfer-no-prev14 found on MetaWorld
results-transfer-metaworld5-no-prev: install
	$(PY) scripts/transfer.py --belief metaworld5 --candidate bounded_wide_mask_no_prev --episodes 10 \
	  --out results/transfer_metaworld5_no_prev

# results/transfer_both8: multi-source. The same recipe on the five MetaWorld tasks and the three robosuite ones in one
# run; the four MetaWorld held-out tasks join its MetaWorld source (frozen + map only; the from-scratch rows are make
# results-transfer's)
results-transfer-both8: install
	$(TRANSFER) --belief both8 --variants transfer scratch memoryless

# results/transfer_robomimic3_no_prev, results/transfer_both8_no_prev: the other two cross-source beliefs with no
# a_{t-1} into the observer, belief and from-scratch rows alike (the from-scratch rows on the four MetaWorld tasks
# are make results-transfer-no-prev14's settings, trained in the same work folder when missing)
results-transfer-robomimic3-no-prev: install
	$(PY) scripts/transfer.py --belief robomimic3 --candidate bounded_wide_mask_no_prev \
	  --out results/transfer_robomimic3_no_prev
results-transfer-both8-no-prev: install
	$(PY) scripts/transfer.py --belief both8 --candidate bounded_wide_mask_no_prev --variants transfer scratch memoryless \
	  --out results/transfer_both8_no_prev

# results/eval_dropout/robomimic: robosuite Lift, PickPlaceCan and NutAssemblySquare under dropout, each method trained on 200
# scripted-expert attempts (successes kept, as robomimic's PH data), the scripted expert beside them;
# results/eval_dropout/robomimic_object: Lift with only the object state dropping (proprioception stays)
RM_DATA = outputs/robomimic/data
RM_ROWS = [expert,membot_lstm_partial10,memoryless_encoder,framestack4]
# the datasets the robosuite targets train on; make robomimic-data RM_ENVS=PickPlaceCan records only that one
RM_ENVS = Lift PickPlaceCan NutAssemblySquare
# the recorder's action_noise: demos where the env runs the command plus noise and the file keeps the clean command
RM_NOISE = 0
# attempts recorded per task (robomimic's PH datasets hold 200 demos); the first 200 of a longer recording are these
RM_EPISODES = 200
robomimic-data: install
	for env in $(RM_ENVS); do \
	  test -f $(RM_DATA)/$$env.hdf5 || $(VENV)/bin/membot record robosuite --env_name=$$env --episodes=$(RM_EPISODES) --workers=2 \
	    --valid_fraction=0 --action_noise=$(RM_NOISE) --output=$(RM_DATA)/$$env.hdf5 || exit 1; \
	  test -f $(RM_DATA)/$$env/meta/info.json || $(VENV)/bin/membot convert robomimic $(RM_DATA)/$$env.hdf5 \
	    --repo_id=local/robomimic_$$env --root=$(RM_DATA)/$$env || exit 1; \
	done

results-robomimic: robomimic-data
	$(VENV)/bin/membot eval-dropout --preset=cpu \
	  --robomimic='{Lift: $(RM_DATA)/Lift, PickPlaceCan: $(RM_DATA)/PickPlaceCan, NutAssemblySquare: $(RM_DATA)/NutAssemblySquare}' \
	  --methods='$(RM_ROWS)' --modes='[iid,burst]' --obs_probs='[0.5,1.0]' --burst_obs_probs='[0.5,1.0]' --seeds='[0]' \
	  --episodes=30
	$(VENV)/bin/membot eval-dropout --preset=cpu --robomimic='{Lift: $(RM_DATA)/Lift}' \
	  --robosuite_dropout=object --methods='[expert,membot_lstm_partial10,memoryless_encoder]' --modes='[iid,burst]' \
	  --obs_probs='[0.5,1.0]' --burst_obs_probs='[0.5,1.0]' --seeds='[0]' --episodes=30 \
	  --output_dir=results/eval_dropout/robomimic_object --work_dir=outputs/eval_dropout/robomimic_object/cpu

# results/eval_dropout/tuned_robomimic: membot tune-dropout on robosuite's PickPlaceCan (make results-robomimic's
# dataset), where every row falls short above, with the one candidate the MetaWorld tuning's validation split chose
# for MEMBOT (no a_{t-1}; the validation placements are scored and reported, not used to choose), then 30 test
# placements a cell with one training seed. One task and one candidate, for CPU time (the grid with the 20,000-step
# candidate is results-tuned-can-long below)
RM_TUNE_ROWS = --methods='[membot_lstm_partial10,memoryless_encoder,framestack4]'
RM_TUNE_SEEDS = --train_seeds='[1000]' --test_seeds='[0]' --test_episodes=30
RM_TUNE_SEEDS3 = --train_seeds='[1000,1001,1002]' --test_seeds='[0]' --test_episodes=30
RM_TUNE = $(RM_TUNE_ROWS) --candidates='[bounded_wide_mask_no_prev]' $(RM_TUNE_SEEDS)
results-tuned-robomimic: install
	$(MAKE) robomimic-data RM_ENVS=PickPlaceCan
	$(VENV)/bin/membot tune-dropout --robomimic='{PickPlaceCan: $(RM_DATA)/PickPlaceCan}' $(RM_TUNE) \
	  --validation_episodes=20 --output_dir=results/eval_dropout/tuned_robomimic --work_dir=outputs/tune_robomimic

# results/eval_dropout/tuned_square: the same on NutAssemblySquare, where every row trained with a_{t-1} got 0-3%
# (results/eval_dropout/robomimic); the same single candidate, its own work dir so the Can run is untouched, 10
# validation placements (with one candidate they choose nothing; Square's 400-step failures dominate the CPU time)
results-tuned-square: install
	$(MAKE) robomimic-data RM_ENVS=NutAssemblySquare
	$(VENV)/bin/membot tune-dropout --robomimic='{NutAssemblySquare: $(RM_DATA)/NutAssemblySquare}' $(RM_TUNE) \
	  --validation_episodes=10 --output_dir=results/eval_dropout/tuned_square --work_dir=outputs/tune_square

# results/eval_dropout/tuned_square_dart: NutAssemblySquare again, from 200 DART-style attempts (the recorder's
# action_noise 0.1 on the arm, clean commands as labels), since traced policies trained on the clean demos close the
# gripper off the handle (results/square_grasp); every row tries the mean and the sampled candidates, the 10
# validation placements choose per row
RM_DART = outputs/robomimic/data_noise
results-tuned-square-dart: install
	$(MAKE) robomimic-data RM_ENVS=NutAssemblySquare RM_DATA=$(RM_DART) RM_NOISE=0.1
	$(VENV)/bin/membot tune-dropout --robomimic='{NutAssemblySquare: $(RM_DART)/NutAssemblySquare}' $(RM_TUNE_ROWS) \
	  --candidates='[bounded_wide_mask_no_prev,bounded_wide_mask_no_prev_sample]' $(RM_TUNE_SEEDS) \
	  --validation_episodes=10 --output_dir=results/eval_dropout/tuned_square_dart --work_dir=outputs/tune_square_dart

# results/eval_dropout/tuned_square_dart3: the same tuning (candidates, validation placements, training seed 1000
# choosing), each chosen setting trained at three training seeds and run on the 30 test placements, so Square's
# figures get a spread over training seeds, as Can's do. Same work dir: seed 1000's runs and test cells are reused
results-tuned-square-dart3: install
	$(MAKE) robomimic-data RM_ENVS=NutAssemblySquare RM_DATA=$(RM_DART) RM_NOISE=0.1
	$(VENV)/bin/membot tune-dropout --robomimic='{NutAssemblySquare: $(RM_DART)/NutAssemblySquare}' $(RM_TUNE_ROWS) \
	  --candidates='[bounded_wide_mask_no_prev,bounded_wide_mask_no_prev_sample]' $(RM_TUNE_SEEDS3) \
	  --validation_episodes=10 --output_dir=results/eval_dropout/tuned_square_dart3 --work_dir=outputs/tune_square_dart

# results/eval_dropout/tuned_square_clean3: MEMBOT alone with the sampled candidate on the clean demos, three
# training seeds on the same 30 test placements, beside tuned_square_dart3's MEMBOT: whether the noisy demos help
# once the spread over training seeds is known (one candidate: the validation placements are scored, not used to choose)
results-tuned-square-clean3: install
	$(MAKE) robomimic-data RM_ENVS=NutAssemblySquare
	$(VENV)/bin/membot tune-dropout --robomimic='{NutAssemblySquare: $(RM_DATA)/NutAssemblySquare}' \
	  --methods='[membot_lstm_partial10]' --candidates='[bounded_wide_mask_no_prev_sample]' $(RM_TUNE_SEEDS3) \
	  --validation_episodes=10 --output_dir=results/eval_dropout/tuned_square_clean3 --work_dir=outputs/tune_square_clean

# results/eval_dropout/tuned_square_matrix3: tuned_square_clean3 again on the same recorded demos converted with
# --rotations=matrix (each quaternion as its rotation matrix's first two columns: the same for q and -q, where
# the nut-to-hand quaternion, kept at w >= 0 near a half turn, shows each sign in half the demo frames), the same
# candidate, seeds and placements: what the orientation inputs cost. Memoryless + encoder beside it, trained the
# same way; frame stack is left out for CPU time (on Can it trained at about 10 steps/s alone here, and on Square
# its failures run to the 400-step horizon)
RM_MATRIX = outputs/robomimic/data_matrix
# robomimic-data's recordings of RM_ENVS converted again with --rotations=matrix, into RM_MATRIX
robomimic-data-matrix: install
	$(MAKE) robomimic-data
	for env in $(RM_ENVS); do \
	  test -f $(RM_MATRIX)/$$env/meta/info.json || $(VENV)/bin/membot convert robomimic $(RM_DATA)/$$env.hdf5 \
	    --rotations=matrix --repo_id=local/robomimic_$${env}_matrix --root=$(RM_MATRIX)/$$env || exit 1; \
	done

# $(call matrix_tune,TASK,ROWS,VALIDATION_EPISODES,NAME,WORK): membot tune-dropout on TASK's matrix demos with ROWS
# (--methods and --candidates) and three training seeds, into results/eval_dropout/NAME (work dir outputs/WORK)
matrix_tune = $(VENV)/bin/membot tune-dropout --robomimic='{$(1): $(RM_MATRIX)/$(1)}' $(2) $(RM_TUNE_SEEDS3) \
	  --validation_episodes=$(3) --output_dir=results/eval_dropout/$(4) --work_dir=outputs/$(5)
SAMPLE_CANDIDATE = --candidates='[bounded_wide_mask_no_prev_sample]'
X5_CANDIDATE = --candidates='[bounded_wide_mask_no_prev_sample_x5]'
# the sampled candidate without a_{t-1} and with it, each training seed's validation placements scoring both
PREV_CANDIDATES = --candidates='[bounded_wide_mask_no_prev_sample$(comma)bounded_wide_mask_sample]' --validation_train_seeds=3
SAMPLE_AND_X5_CANDIDATES = --candidates='[bounded_wide_mask_no_prev_sample,bounded_wide_mask_no_prev_sample_x5]'
# the rows with an encoder, tried with the sampled candidate and the same with a one-layer encoder
ENCODER_ROWS = --methods='[membot_lstm_partial10,memoryless_encoder]' \
	  --candidates='[bounded_wide_mask_no_prev_sample,bounded_wide_mask_no_prev_sample_enc1]'
# the plain memoryless rows: on masked frames (memoryless) and on whole frames only (memoryless_clean)
MEMORYLESS_ROWS = --methods='[memoryless,memoryless_clean]' $(SAMPLE_CANDIDATE)
results-tuned-square-matrix3: install
	$(MAKE) robomimic-data-matrix RM_ENVS=NutAssemblySquare
	$(call matrix_tune,NutAssemblySquare,--methods='[membot_lstm_partial10$(comma)memoryless_encoder]' $(SAMPLE_CANDIDATE),10,tuned_square_matrix3,tune_square_matrix)

# results/eval_dropout/tuned_lift_matrix3: Lift the way tuned_square_matrix3 and tuned_can_matrix3 ran (matrix
# orientations, the sampled candidate, three training seeds, 30 test placements), with the plain memoryless and
# memoryless + encoder rows beside MEMBOT: Lift's figures had rested on one training seed (frame stack is left out
# for CPU time)
results-tuned-lift-matrix3: install
	$(MAKE) robomimic-data-matrix RM_ENVS=Lift
	$(call matrix_tune,Lift,--methods='[membot_lstm_partial10$(comma)memoryless_encoder$(comma)memoryless]' $(SAMPLE_CANDIDATE),10,tuned_lift_matrix3,tune_lift_matrix)

# results/eval_dropout/tuned_lift_matrix3_acting: MEMBOT on the same Lift demos with the mean action as a candidate
# beside the draws (the two share one training per seed), the 10 validation placements choosing, as tuned_can_sample
# chose on Can. Same work dir: tuned_lift_matrix3's runs and cells are reused
results-tuned-lift-matrix3-acting: install
	$(MAKE) robomimic-data-matrix RM_ENVS=Lift
	$(call matrix_tune,Lift,--methods='[membot_lstm_partial10]' --candidates='[bounded_wide_mask_no_prev$(comma)bounded_wide_mask_no_prev_sample]',10,tuned_lift_matrix3_acting,tune_lift_matrix)

# results/eval_dropout/tuned_lift_matrix3_prev: MEMBOT on the same Lift demos with a_{t-1} fed to its observer and
# without (the sampled candidate and the same with the input), 10 validation placements at each of the three training
# seeds choosing: the robosuite check of whether the policy's default should leave a_{t-1} out (docs/evaluation-notes.md).
# Same work dir: tuned_lift_matrix3's runs are reused
results-tuned-lift-matrix3-prev: install
	$(MAKE) robomimic-data-matrix RM_ENVS=Lift
	$(call matrix_tune,Lift,--methods='[membot_lstm_partial10]' $(PREV_CANDIDATES),10,tuned_lift_matrix3_prev,tune_lift_matrix)

# results/eval_dropout/tuned_square_matrix_encoder: tuned_square_matrix3's rows (MEMBOT, memoryless + encoder) tried
# with its candidate and the same with a one-layer encoder (as results-tuned-can-matrix-encoder), the validation
# placements choosing per row; the same seeds and test placements. Same work dir: the first candidate's runs are
# tuned_square_matrix3's
results-tuned-square-matrix-encoder: install
	$(MAKE) robomimic-data-matrix RM_ENVS=NutAssemblySquare
	$(call matrix_tune,NutAssemblySquare,$(ENCODER_ROWS),10,tuned_square_matrix_encoder,tune_square_matrix)

# results/eval_dropout/tuned_square_matrix_memoryless: the plain memoryless rows beside tuned_square_matrix3's,
# trained the same way (the candidate, seeds and placements): on masked frames (memoryless) and on whole frames only
# (memoryless_clean). Same work dir, so a folder that holds both runs shares their checkpoints
results-tuned-square-matrix-memoryless: install
	$(MAKE) robomimic-data-matrix RM_ENVS=NutAssemblySquare
	$(call matrix_tune,NutAssemblySquare,$(MEMORYLESS_ROWS),10,tuned_square_matrix_memoryless,tune_square_matrix)

# results/eval_dropout/tuned_square_matrix3_1000: MEMBOT as in tuned_square_matrix3 (the same candidate, 5,000 steps,
# seeds and placements) from 1,000 recorded attempts instead of 200: whether Square is short of demos. The first 200
# attempts are robomimic-data's (demo k is placed from seed k); the placements it is tested on are never a demo's
RM_DATA_1000 = outputs/robomimic/data_1000
# $(call rm_1000_data,TASK): robomimic-data-matrix's goal and settings for TASK's 1,000 attempts (`$(MAKE)` of it
# records and converts them where missing)
rm_1000_data = robomimic-data-matrix RM_ENVS=$(1) RM_EPISODES=1000 RM_DATA=$(RM_DATA_1000) \
	  RM_MATRIX=$(RM_DATA_1000)_matrix
SQUARE_1000_DATA = $(call rm_1000_data,NutAssemblySquare)
# $(call rm_1000_tune,TASK,ROWS,SEEDS,NAME,WORK): membot tune-dropout on TASK's 1,000-attempt demos with ROWS
# (--methods and --candidates) and SEEDS, 10 validation placements, into results/eval_dropout/NAME (work dir
# outputs/WORK)
rm_1000_tune = $(VENV)/bin/membot tune-dropout --robomimic='{$(1): $(RM_DATA_1000)_matrix/$(1)}' \
	  $(2) $(3) --validation_episodes=10 --output_dir=results/eval_dropout/$(4) --work_dir=outputs/$(5)
results-tuned-square-matrix3-1000: install
	$(MAKE) $(SQUARE_1000_DATA)
	$(call rm_1000_tune,NutAssemblySquare,--methods='[membot_lstm_partial10]' $(SAMPLE_CANDIDATE),$(RM_TUNE_SEEDS3),tuned_square_matrix3_1000,tune_square_matrix_1000)

# results/eval_dropout/tuned_square_matrix3_1000_x5: the same 1,000 attempts, MEMBOT tried with that candidate and
# with five times its steps (_x5: about as many passes over the 975 demos as 5,000 steps make over the 188 of 200
# attempts), the 10 validation placements choosing, then three training seeds on the 30 test placements. Same work
# dir as the run above: its seed-1000 checkpoint and cells are reused
results-tuned-square-matrix3-1000-x5: install
	$(MAKE) $(SQUARE_1000_DATA)
	$(call rm_1000_tune,NutAssemblySquare,--methods='[membot_lstm_partial10]' $(SAMPLE_AND_X5_CANDIDATES),$(RM_TUNE_SEEDS3),tuned_square_matrix3_1000_x5,tune_square_matrix_1000)

# results/eval_dropout/tuned_lift_matrix3_1000_x5: Lift the way tuned_square_matrix3_1000_x5 ran (1,000 recorded
# attempts, the sampled candidate at 5,000 and at 25,000 steps, the 10 validation placements choosing, three
# training seeds on the 30 test placements): tuned_lift_matrix3's 200 demos left training seed 1002 at 24 of 30
LIFT_1000_DATA = $(call rm_1000_data,Lift)
results-tuned-lift-matrix3-1000-x5: install
	$(MAKE) $(LIFT_1000_DATA)
	$(call rm_1000_tune,Lift,--methods='[membot_lstm_partial10]' $(SAMPLE_AND_X5_CANDIDATES),$(RM_TUNE_SEEDS3),tuned_lift_matrix3_1000_x5,tune_lift_matrix_1000)

# results/eval_dropout/tuned_lift_matrix3_1000_x5_val3: the same candidates, seeds and placements, all three training
# seeds scoring the candidates on the validation placements (pooled), where one did above: seed 1000 scored both
# 100 / 100 / 100 of 10 there and the tie went to the cheaper candidate. Same work dir: its runs and cells are reused
results-tuned-lift-matrix3-1000-x5-val3: install
	$(MAKE) $(LIFT_1000_DATA)
	$(call rm_1000_tune,Lift,--methods='[membot_lstm_partial10]' $(SAMPLE_AND_X5_CANDIDATES) --validation_train_seeds=3,$(RM_TUNE_SEEDS3),tuned_lift_matrix3_1000_x5_val3,tune_lift_matrix_1000)

# results/eval_dropout/tuned_lift_matrix3_1000_x5_memoryless and _framestack: the baselines on the same 1,000 Lift
# attempts with the setting MEMBOT's three-seed validation chose there (_x5), as Square's run below: the plain
# memoryless and memoryless + encoder rows at the three training seeds, frame stack at seed 1000 (it trains slower)
results-tuned-lift-matrix3-1000-x5-memoryless: install
	$(MAKE) $(LIFT_1000_DATA)
	$(call rm_1000_tune,Lift,--methods='[memoryless_encoder$(comma)memoryless]' $(X5_CANDIDATE),$(RM_TUNE_SEEDS3),tuned_lift_matrix3_1000_x5_memoryless,tune_lift_matrix_1000_memoryless)
results-tuned-lift-matrix3-1000-x5-framestack: install
	$(MAKE) $(LIFT_1000_DATA)
	$(call rm_1000_tune,Lift,--methods='[framestack4]' $(X5_CANDIDATE),$(RM_TUNE_SEEDS),tuned_lift_matrix3_1000_x5_framestack,tune_lift_matrix_1000_framestack)

# results/eval_dropout/tuned_lift_matrix3_1000_x5_partial30: Lift the way tuned_square_matrix3_1000_x5_partial30 ran
# (Partial-30 with the setting Partial-10's validation chose here, _x5; three seeds scoring it on validation): the
# window Square's bursts asked for, on the third robosuite task
results-tuned-lift-matrix3-1000-x5-partial30: install
	$(MAKE) $(LIFT_1000_DATA)
	$(call rm_1000_tune,Lift,--methods='[membot_lstm_partial30]' $(X5_CANDIDATE) --validation_train_seeds=3,$(RM_TUNE_SEEDS3),tuned_lift_matrix3_1000_x5_partial30,tune_lift_matrix_1000_partial30)

# results/eval_dropout/tuned_square_matrix3_1000_x5_memoryless: the plain memoryless and memoryless + encoder rows
# on the same 1,000 attempts with the setting MEMBOT's validation chose there (_x5, 25,000 steps), the same seeds and
# placements: the baselines at MEMBOT's budget (frame stack is left out for CPU time, as in tuned_square_matrix3)
results-tuned-square-matrix3-1000-x5-memoryless: install
	$(MAKE) $(SQUARE_1000_DATA)
	$(call rm_1000_tune,NutAssemblySquare,--methods='[memoryless_encoder$(comma)memoryless]' $(X5_CANDIDATE),$(RM_TUNE_SEEDS3),tuned_square_matrix3_1000_x5_memoryless,tune_square_matrix_1000_memoryless)

# results/eval_dropout/tuned_square_matrix3_1000_x5_framestack: frame stack the same way, at training seed 1000 only
# (it trained at about 10 steps/s here, MEMBOT at about 24): the one seed the rows above can be compared with
results-tuned-square-matrix3-1000-x5-framestack: install
	$(MAKE) $(SQUARE_1000_DATA)
	$(call rm_1000_tune,NutAssemblySquare,--methods='[framestack4]' $(X5_CANDIDATE),$(RM_TUNE_SEEDS),tuned_square_matrix3_1000_x5_framestack,tune_square_matrix_1000_framestack)

# results/eval_dropout/tuned_square_matrix3_1000_x5_val3: Partial-10 at its chosen setting (_x5) with all three
# training seeds scoring it on the validation placements, as Partial-30 below is: the two windows' validation scores
# on the same seeds and placements. Its checkpoints and test cells are tuned_square_matrix3_1000_x5's (same work dir)
results-tuned-square-matrix3-1000-x5-val3: install
	$(MAKE) $(SQUARE_1000_DATA)
	$(call rm_1000_tune,NutAssemblySquare,--methods='[membot_lstm_partial10]' $(X5_CANDIDATE) --validation_train_seeds=3,$(RM_TUNE_SEEDS3),tuned_square_matrix3_1000_x5_val3,tune_square_matrix_1000)

# results/eval_dropout/tuned_square_matrix3_1000_x5_partial30: MEMBOT-LSTM with a 30-frame window (Partial-30) in place
# of Partial-10, with the setting Partial-10's validation chose here (_x5), the same seeds and placements, all three
# training seeds scoring it on the validation placements: a window that holds the outages bursts make in Square's
# 400-step episodes (docs/evaluation-notes.md)
results-tuned-square-matrix3-1000-x5-partial30: install
	$(MAKE) $(SQUARE_1000_DATA)
	$(call rm_1000_tune,NutAssemblySquare,--methods='[membot_lstm_partial30]' $(X5_CANDIDATE) --validation_train_seeds=3,$(RM_TUNE_SEEDS3),tuned_square_matrix3_1000_x5_partial30,tune_square_matrix_1000_partial30)

# results/outage_lengths: how long burst dropout's outages get in Square's 400-step episodes (the mask process alone,
# at mask seeds no evaluation uses), and both MEMBOT windows' burst episodes binned by the longest outage their masks
# held (scripts/outage_lengths.py; seconds, from the committed episodes, running the runs where missing)
OUTAGE_RUNS = tuned_square_matrix3_1000_x5 tuned_square_matrix3_1000_x5_partial30
results-outage-lengths: install
	for run in $(OUTAGE_RUNS); do \
	  test -f results/eval_dropout/$$run/episodes.csv || $(MAKE) results-$$(echo $$run | tr _ -) || exit 1; \
	done
	$(PY) scripts/outage_lengths.py --runs $(OUTAGE_RUNS) --output=results/outage_lengths

# the sampled candidate (bounded_wide_mask_no_prev_sample) as eval-dropout options, for MEMBOT alone
SQ_SAMPLE = --methods='[membot_lstm_partial10]' --train_steps=5000 --lr=3e-4 --policy_overrides='{bc_likelihood: \
	  bounded_mean, head_init_scale: 0.01, p_mask_max: 0.7, observer_input_prev_action: false, action_selection: sample}'
# results/square_grasp: whether MEMBOT reaches Square's handle as the expert does, closes there, lifts the nut or
# jams it on the peg (scripts/square_grasp.py, against the demos' own grasps), trained on the clean demos and on the
# DART-style ones: the validation cell at p = 1.0 (10 placements) with the sampled candidate's settings, then membot
# trace of that cell. The DART checkpoint is results-tuned-square-dart's sampled candidate (run when missing), so its
# cell is that run's validation cell
SQ_GRASP = $(SQ_SAMPLE) --split=validation --modes='[iid]' --obs_probs='[1.0]' --seeds='[0]' --episodes=10
SQ_DART_CKPT = outputs/tune_square_dart/bounded_wide_mask_no_prev_sample/checkpoints/robomimic/NutAssemblySquare/membot_lstm_partial10/checkpoints/last/pretrained_model
# $(call square_grasp,DATA,NAME,EXTRA): run the cell on DATA's Square dataset (training unless EXTRA names a
# checkpoint), then trace it to outputs/square_grasp/NAME.csv
square_grasp = $(VENV)/bin/membot eval-dropout --robomimic='{NutAssemblySquare: $(1)/NutAssemblySquare}' $(SQ_GRASP) $(3) \
	  --output_dir=outputs/square_grasp/$(2) --work_dir=outputs/square_grasp/$(2)_work && \
	$(VENV)/bin/membot trace --robomimic='{NutAssemblySquare: $(1)/NutAssemblySquare}' $(SQ_GRASP) $(3) \
	  --output_dir=outputs/square_grasp/$(2) --work_dir=outputs/square_grasp/$(2)_work \
	  --trace_output=outputs/square_grasp/$(2).csv
results-square-grasp: install
	mkdir -p outputs/square_grasp && date +%s > outputs/square_grasp/started
	$(MAKE) robomimic-data RM_ENVS=NutAssemblySquare
	test -d $(SQ_DART_CKPT) || $(MAKE) results-tuned-square-dart
	$(call square_grasp,$(RM_DATA),clean,)
	$(call square_grasp,$(RM_DART),dart,--checkpoints='{membot_lstm_partial10@NutAssemblySquare: $(SQ_DART_CKPT)}')
	$(PY) scripts/square_grasp.py --dataset=$(RM_DATA)/NutAssemblySquare \
	  --trace clean=outputs/square_grasp/clean.csv dart=outputs/square_grasp/dart.csv --output=results/square_grasp \
	  --started=$$(cat outputs/square_grasp/started)

# results/eval_dropout/square_clean_sample: the clean-demo MEMBOT of results-square-grasp (the sampled candidate,
# training seed 1000) on the test placements of results-tuned-square-dart, so that acting by draws and the noisy demos
# can be told apart: the same checkpoint folder, so it trains only when that is missing
results-square-clean-sample: install
	$(MAKE) robomimic-data RM_ENVS=NutAssemblySquare
	$(VENV)/bin/membot eval-dropout --robomimic='{NutAssemblySquare: $(RM_DATA)/NutAssemblySquare}' $(SQ_SAMPLE) \
	  --modes='[iid,burst]' --obs_probs='[0.5,1.0]' --burst_obs_probs='[0.5,1.0]' --seeds='[0]' --episodes=30 \
	  --output_dir=results/eval_dropout/square_clean_sample --work_dir=outputs/square_grasp/clean_work

# results/eval_dropout/tuned_can_long: PickPlaceCan again with a second candidate, the same settings at four times the
# steps (20,000; ~40 passes over the demos at batch 64), for every row; the validation placements choose between the
# two per row. Its work dir is the Can run's, so a folder that holds that run trains only the longer candidate
results-tuned-can-long: install
	$(MAKE) robomimic-data RM_ENVS=PickPlaceCan
	$(VENV)/bin/membot tune-dropout --robomimic='{PickPlaceCan: $(RM_DATA)/PickPlaceCan}' $(RM_TUNE_ROWS) \
	  --candidates='[bounded_wide_mask_no_prev,bounded_wide_mask_no_prev_x4]' $(RM_TUNE_SEEDS) \
	  --validation_episodes=20 --output_dir=results/eval_dropout/tuned_can_long --work_dir=outputs/tune_robomimic

# results/eval_dropout/tuned_can_sample: the same two candidates and a third, the 5,000-step training acting by a draw
# from its heads instead of their mean (policy.action_selection=sample; can_p_curve's failures stall open-handed
# over the can). Every row gets all three; the validation placements choose per row (training seed 1000), and each
# chosen setting is trained with three seeds for the test placements. Same work dir: a folder that holds the two runs
# above trains only the third candidate and the two extra seeds
comma := ,
# $(call can_tune,CANDIDATES,FOLDER): every row tries CANDIDATES on Can, validation at training seed 1000, three seeds
can_tune = $(VENV)/bin/membot tune-dropout --robomimic='{PickPlaceCan: $(RM_DATA)/PickPlaceCan}' $(RM_TUNE_ROWS) \
	  --candidates='[$(1)]' $(RM_TUNE_SEEDS3) --validation_episodes=20 --output_dir=results/eval_dropout/$(2) \
	  --work_dir=outputs/tune_robomimic
results-tuned-can-sample: install
	$(MAKE) robomimic-data RM_ENVS=PickPlaceCan
	$(call can_tune,bounded_wide_mask_no_prev$(comma)bounded_wide_mask_no_prev_x4$(comma)bounded_wide_mask_no_prev_sample,tuned_can_sample)

# results/eval_dropout/tuned_can_val2: whether acting by draws is chosen when two training seeds score the candidates
# on the validation placements (1000 and 1001, pooled), the mean and the sampled 5,000-step candidates for every row;
# the same three test seeds. Same work dir: what results-tuned-can-sample trained is reused
results-tuned-can-val2: install
	$(MAKE) robomimic-data RM_ENVS=PickPlaceCan
	$(VENV)/bin/membot tune-dropout --robomimic='{PickPlaceCan: $(RM_DATA)/PickPlaceCan}' $(RM_TUNE_ROWS) \
	  --candidates='[bounded_wide_mask_no_prev,bounded_wide_mask_no_prev_sample]' \
	  --train_seeds='[1000,1001,1002]' --validation_train_seeds=2 --test_seeds='[0]' --test_episodes=30 \
	  --validation_episodes=20 --output_dir=results/eval_dropout/tuned_can_val2 --work_dir=outputs/tune_robomimic

# results/eval_dropout/tuned_can_gmm: robomimic's mixture head (gmm_wide_mask_no_prev_sample: five modes, acting by
# a drawn mode's mean) beside the sampled Gaussian head that results-tuned-can-sample chose, for every row; validation
# at training seed 1000, three training seeds on the test placements. Same work dir: what is trained there is reused
results-tuned-can-gmm: install
	$(MAKE) robomimic-data RM_ENVS=PickPlaceCan
	$(call can_tune,bounded_wide_mask_no_prev_sample$(comma)gmm_wide_mask_no_prev_sample,tuned_can_gmm)

# results/eval_dropout/tuned_can_matrix3: tuned_can_gmm's MEMBOT and memoryless + encoder rows (the candidate both
# chose, the same seeds, validation and test placements) on the Can demos converted with --rotations=matrix, and
# frame stack with that candidate too (tuned_can_sample's frame-stack row is its quaternion counterpart)
results-tuned-can-matrix3: install
	$(MAKE) robomimic-data-matrix RM_ENVS=PickPlaceCan
	$(call matrix_tune,PickPlaceCan,--methods='[membot_lstm_partial10$(comma)memoryless_encoder$(comma)framestack4]' $(SAMPLE_CANDIDATE),20,tuned_can_matrix3,tune_can_matrix)

# results/eval_dropout/tuned_can_matrix3_prev: tuned_can_matrix3's MEMBOT with a_{t-1} fed to its observer and without
# (its candidate and the same with the input), 20 validation placements at each of the three training seeds choosing,
# as results-tuned-lift-matrix3-prev asks on Lift
results-tuned-can-matrix3-prev: install
	$(MAKE) robomimic-data-matrix RM_ENVS=PickPlaceCan
	$(call matrix_tune,PickPlaceCan,--methods='[membot_lstm_partial10]' $(PREV_CANDIDATES),20,tuned_can_matrix3_prev,tune_can_matrix)

# results/eval_dropout/tuned_can_matrix3_partial30: tuned_can_matrix3's MEMBOT with the 30-frame window Square's
# bursts asked for (membot_lstm_partial30), the same candidate, seeds and placements: whether the window Square needs
# costs Can anything
results-tuned-can-matrix3-partial30: install
	$(MAKE) robomimic-data-matrix RM_ENVS=PickPlaceCan
	$(call matrix_tune,PickPlaceCan,--methods='[membot_lstm_partial30]' $(SAMPLE_CANDIDATE),20,tuned_can_matrix3_partial30,tune_can_matrix_partial30)

# results/eval_dropout/tuned_can_matrix_memoryless: the plain memoryless rows beside tuned_can_matrix3's, trained the
# same way (the candidate, seeds and placements): on masked frames (memoryless) and on whole frames only
# (memoryless_clean). Same work dir, so a folder that holds both runs shares their checkpoints
results-tuned-can-matrix-memoryless: install
	$(MAKE) robomimic-data-matrix RM_ENVS=PickPlaceCan
	$(call matrix_tune,PickPlaceCan,$(MEMORYLESS_ROWS),20,tuned_can_matrix_memoryless,tune_can_matrix)

# results/eval_dropout/tuned_can_matrix_encoder: the rows with an encoder (MEMBOT, memoryless + encoder) tried with
# tuned_can_matrix3's candidate and the same with a one-layer encoder, the validation placements choosing per row;
# the same seeds and test placements. Memoryless + encoder scored 69 with every frame there against the plain MLP's
# 96-99 (tuned_can_matrix_memoryless): a baseline below what its inputs allow. Same work dir, so the first
# candidate's runs are tuned_can_matrix3's
results-tuned-can-matrix-encoder: install
	$(MAKE) robomimic-data-matrix RM_ENVS=PickPlaceCan
	$(call matrix_tune,PickPlaceCan,$(ENCODER_ROWS),20,tuned_can_matrix_encoder,tune_can_matrix)

# results/eval_dropout/can_p_curve: the Can MEMBOT checkpoint results-tuned-can-long chose (its selection.json names
# the candidate), on the validation placements it was chosen on, at five iid levels between half the frames and all;
# can_p_curve_sample: the same for the checkpoint results-tuned-can-sample chose (training seed 1000's)
can_chosen = outputs/tune_robomimic/$(shell $(PY) -c "import json; print(json.load(open('results/eval_dropout/$(1)/selection.json'))['chosen']['membot_lstm_partial10'])")/checkpoints/robomimic/PickPlaceCan/membot_lstm_partial10/checkpoints/last/pretrained_model
can_p_curve = $(VENV)/bin/membot eval-dropout --robomimic='{PickPlaceCan: $(RM_DATA)/PickPlaceCan}' \
	  --methods='[membot_lstm_partial10]' --checkpoints='{membot_lstm_partial10@PickPlaceCan: $(call can_chosen,$(1))}' \
	  --split=validation --modes='[iid]' --obs_probs='[0.5,0.7,0.85,0.95,1.0]' --seeds='[0]' --episodes=20 \
	  --output_dir=results/eval_dropout/$(2) --work_dir=outputs/eval_dropout/$(2)
# the tuning runs only when its chosen checkpoint is missing (a fresh clone), so a rerun keeps its folder's record
results-can-p-curve: install
	test -d $(call can_chosen,tuned_can_long) || $(MAKE) results-tuned-can-long
	$(call can_p_curve,tuned_can_long,can_p_curve)
results-can-p-curve-sample: install
	test -d $(call can_chosen,tuned_can_sample) || $(MAKE) results-tuned-can-sample
	$(call can_p_curve,tuned_can_sample,can_p_curve_sample)

# results/eval_dropout/pixels and pixels_cameras: MEMBOT on a 64x64 corner camera with proprioception only (objects
# and goals are seen by the camera), beside a memoryless pixel policy trained the same way; outages hide every sensor
# (pixels) or the camera alone (pixels_cameras; its p = 0, the camera never seen, shows what the camera is used for).
# Both settings share their checkpoints (one work_dir). The state demo
# recipe at batch 32, conv channels [16,16,16] for CPU time, nothing tuned; the decoder reconstructs the environment
# state the dataset keeps (policy.recon_target), so the belief must carry where objects and goals are
PIXEL_COMMON = --preset=cpu --tasks='[plate-slide-v3,drawer-close-v3]' --methods='[membot_lstm_partial10,memoryless_encoder]' \
  --modes='[iid]' --obs_probs='[0.5,0.75,1.0]' --seeds='[0,1,2]' --episodes=10 --demo_episodes=60 \
  --batch_size=32 --lr=3e-4 --cameras='[corner]' --image_size=64 --state=proprio \
  --dataset_repo_id=local/membot_pixels_corner64
PIXEL_POLICY = image_channels: [16,16,16], recon_target: environment_state
PIXEL_ARGS = $(PIXEL_COMMON) --policy_overrides='{$(PIXEL_POLICY)}'
PIXEL_STEPS = 3000
PIXEL_WORK = outputs/eval_dropout/pixels/steps
PIXEL_NOTE = --selection_note='not tuned on a validation split (the state demo recipe, lr 3e-4, at batch 32 and $(PIXEL_STEPS) steps; conv channels [16,16,16] chosen for CPU time; no random shift, chosen by a training-data check of camera use, docs/evaluation-notes.md)'
results-pixels: install
	MUJOCO_GL=egl $(VENV)/bin/membot eval-dropout $(PIXEL_ARGS) --train_steps=$(PIXEL_STEPS) \
	  --camera_dropout=all --work_dir=$(PIXEL_WORK)$(PIXEL_STEPS) $(PIXEL_NOTE)
	MUJOCO_GL=egl $(VENV)/bin/membot eval-dropout $(PIXEL_ARGS) --train_steps=$(PIXEL_STEPS) \
	  --camera_dropout=cameras --obs_probs='[0.0,0.5,0.75,1.0]' --work_dir=$(PIXEL_WORK)$(PIXEL_STEPS) $(PIXEL_NOTE)

# results/eval_dropout/pixels_no_prev and pixels_no_prev_cameras: the same dataset, steps and encoder, with the
# training settings the state tuning's validation split chose for MEMBOT (bounded likelihood, masks up to 0.7, no
# a_{t-1} into the observer; results/eval_dropout/tuned/selection.md), given to both rows
PIXEL_NO_PREV_POLICY = --policy_overrides='{$(PIXEL_POLICY), bc_likelihood: bounded_mean, head_init_scale: 0.01, p_mask_max: 0.7, observer_input_prev_action: false}'
PIXEL_NO_PREV = $(PIXEL_NO_PREV_POLICY) --work_dir=outputs/eval_dropout/pixels_no_prev/steps$(PIXEL_STEPS) \
  --selection_note='not tuned on pixels: the MEMBOT settings the state tuning chose on its validation split (results/eval_dropout/tuned/selection.md), at batch 32 and $(PIXEL_STEPS) steps, for both rows; conv channels [16,16,16] for CPU time'
results-pixels-no-prev: install
	MUJOCO_GL=egl $(VENV)/bin/membot eval-dropout $(PIXEL_COMMON) --train_steps=$(PIXEL_STEPS) $(PIXEL_NO_PREV) \
	  --camera_dropout=all --output_dir=results/eval_dropout/pixels_no_prev
	MUJOCO_GL=egl $(VENV)/bin/membot eval-dropout $(PIXEL_COMMON) --train_steps=$(PIXEL_STEPS) $(PIXEL_NO_PREV) \
	  --camera_dropout=cameras --obs_probs='[0.0,0.5,0.75,1.0]' --output_dir=results/eval_dropout/pixels_no_prev_cameras

# results/eval_dropout/pixels_steps and pixels_steps_cameras: the same recipe, each row's training steps (3,000,
# 6,000 or 12,000) chosen on the validation split (MT1 seed 2000 + s: 2 seeds x 10 episodes, the camera dropping
# alone at p = 0.5 and 1.0) from the checkpoints of one 12,000-step run (scripts/choose_steps.py; selection.md says
# what won)
PIXEL_STEPS_DIR = results/eval_dropout/pixels_steps
results-pixels-steps: install
	MUJOCO_GL=egl $(PY) scripts/choose_steps.py --steps 3000 6000 12000 --out $(PIXEL_STEPS_DIR) \
	  --common="$(PIXEL_COMMON) $(PIXEL_NO_PREV_POLICY) --work_dir=outputs/eval_dropout/pixels_steps \
	    --selection_note='not tuned on pixels but for the steps: the MEMBOT settings the state tuning chose on its validation split (results/eval_dropout/tuned/selection.md), at batch 32, for both rows; conv channels [16,16,16] for CPU time'" \
	  --validation="--camera_dropout=cameras --obs_probs=[0.5,1.0] --seeds=[0,1] --episodes=10" \
	  --test="--camera_dropout=all --output_dir=$(PIXEL_STEPS_DIR)" \
	  --test="--camera_dropout=cameras --obs_probs=[0.0,0.5,0.75,1.0] --output_dir=$(PIXEL_STEPS_DIR)_cameras"

# results/eval_dropout/pixels_steps_seed<N> and pixels_steps_seed<N>_cameras: the steps results-pixels-steps chose
# (12,000 for both rows), trained again at training seed N (1001, 1002), on the same test cells
PIXEL_TRAIN_SEEDS = 1001 1002
PIXEL_SEED_ARGS = $(PIXEL_COMMON) $(PIXEL_NO_PREV_POLICY) --work_dir=outputs/eval_dropout/pixels_steps --train_steps=12000 \
  --train_seed=$* --selection_note='the steps make results-pixels-steps chose on validation at training seed 1000 (12000 for both rows; results/eval_dropout/pixels_steps/selection.md), trained at training seed $*; the other settings not tuned on pixels: the MEMBOT settings the state tuning chose on its validation split (results/eval_dropout/tuned/selection.md), at batch 32, for both rows; conv channels [16,16,16] for CPU time'
$(PIXEL_TRAIN_SEEDS:%=results-pixels-steps-seed%): results-pixels-steps-seed%: install
	MUJOCO_GL=egl $(VENV)/bin/membot eval-dropout $(PIXEL_SEED_ARGS) --camera_dropout=all \
	  --output_dir=results/eval_dropout/pixels_steps_seed$*
	MUJOCO_GL=egl $(VENV)/bin/membot eval-dropout $(PIXEL_SEED_ARGS) --camera_dropout=cameras \
	  --obs_probs='[0.0,0.5,0.75,1.0]' --output_dir=results/eval_dropout/pixels_steps_seed$*_cameras

# every training seed of the chosen pixel setting: the README's pooled block reads their folders
results-pixels-seeds: results-pixels-steps $(PIXEL_TRAIN_SEEDS:%=results-pixels-steps-seed%)

# results/eval_dropout/pixels_act and pixels_act_cameras: a reference row from LeRobot's own camera policy, ACT,
# trained by lerobot-train on the pixel dataset less observation.environment_state (LeRobot's dataset editor; ACT
# would act on it, and the env gives only the camera and proprioception), acted by eval-dropout on the same test
# cells as the pixel rows. Small for CPU time and not tuned: no VAE (scripted demos), a 10-step chunk run whole,
# lr 1e-4 from scratch (no ImageNet weights here), batch 32, 3,000 steps (the pixel rows' first recipe)
PIXEL_ACT = outputs/pixels_act
PIXEL_ACT_STEPS = 3000
PIXEL_ACT_MODEL = $(PIXEL_ACT)/train/checkpoints/last/pretrained_model
PIXEL_ACT_TRAIN = --policy.type=act --dataset.repo_id=local/membot_pixels_corner64_noenv --dataset.root=$(PIXEL_ACT)/dataset \
  --policy.pretrained_backbone_weights=null --policy.device=cpu --policy.push_to_hub=false --policy.dim_model=128 \
  --policy.n_heads=4 --policy.dim_feedforward=512 --policy.n_encoder_layers=2 --policy.n_decoder_layers=1 \
  --policy.use_vae=false --policy.chunk_size=10 --policy.n_action_steps=10 --policy.optimizer_lr=1e-4 \
  --policy.optimizer_lr_backbone=1e-4 --steps=$(PIXEL_ACT_STEPS) --batch_size=32 --num_workers=0 --save_freq=500 \
  --log_freq=100 --seed=1000 --output_dir=$(PIXEL_ACT)/train --wandb.enable=false
PIXEL_ACT_EVAL = $(PIXEL_COMMON) --methods='[lerobot_act]' --checkpoints='{lerobot_act: $(PIXEL_ACT_MODEL)}' \
  --work_dir=$(PIXEL_ACT)/eval --selection_note='a reference row, not tuned: LeRobot ACT as make results-pixels-act trains it ($(PIXEL_ACT_STEPS) steps, batch 32, lr 1e-4, no VAE, 10-step chunks run whole)'
results-pixels-act: install
	@# the pixel rows' dataset (eval-dropout collects it the same way when it is missing)
	test -f "$$($(PY) -c "from membot.data.writing import default_root; print(default_root('local/membot_pixels_corner64'))")/meta/info.json" \
	  || MUJOCO_GL=egl $(VENV)/bin/membot collect metaworld \
	  --tasks='[plate-slide-v3,drawer-close-v3]' --episodes=60 --cameras='[corner]' --image_size=64 --state=proprio \
	  --repo_id=local/membot_pixels_corner64
	test -f $(PIXEL_ACT)/dataset/meta/info.json || $(VENV)/bin/lerobot-edit-dataset --repo_id=local/membot_pixels_corner64 \
	  --new_repo_id=local/membot_pixels_corner64_noenv --new_root=$(PIXEL_ACT)/dataset --operation.type=remove_feature \
	  --operation.feature_names="['observation.environment_state']"
	@# a finished run is kept; an interrupted one resumes from its last checkpoint
	if [ ! -d $(PIXEL_ACT)/train/checkpoints/last ]; then $(VENV)/bin/lerobot-train $(PIXEL_ACT_TRAIN); \
	elif [ ! -d $(PIXEL_ACT)/train/checkpoints/$$(printf %06d $(PIXEL_ACT_STEPS)) ]; then $(VENV)/bin/lerobot-train \
	  --resume=true --config_path=$(PIXEL_ACT_MODEL)/train_config.json; fi
	MUJOCO_GL=egl $(VENV)/bin/membot eval-dropout $(PIXEL_ACT_EVAL) --camera_dropout=all --output_dir=results/eval_dropout/pixels_act
	MUJOCO_GL=egl $(VENV)/bin/membot eval-dropout $(PIXEL_ACT_EVAL) --camera_dropout=cameras \
	  --obs_probs='[0.0,0.5,0.75,1.0]' --output_dir=results/eval_dropout/pixels_act_cameras

# results/eval_dropout/robomimic_pixels: robosuite Lift from a 64x64 agentview camera and proprioception only (the
# cube is seen by the camera alone): 100 scripted attempts recorded with the camera (successes kept), the MetaWorld
# pixel recipe (batch 32, 3,000 steps, conv channels [16,16,16]), nothing tuned, 200-step episodes for CPU time
# (robomimic rolls Lift out for 400); outages hide the camera while the state stays, and p = 0 (the camera never
# seen) shows what it is used for
RM_PIXELS = outputs/robomimic/pixels
results-robomimic-pixels: install
	test -f $(RM_PIXELS)/Lift.hdf5 || MUJOCO_GL=egl $(VENV)/bin/membot record robosuite --env_name=Lift --episodes=100 \
	  --valid_fraction=0 --cameras='[agentview]' --image_size=64 --output=$(RM_PIXELS)/Lift.hdf5
	test -f $(RM_PIXELS)/Lift/meta/info.json || $(VENV)/bin/membot convert robomimic $(RM_PIXELS)/Lift.hdf5 \
	  --obs_keys='[robot0_eef_pos,robot0_eef_quat,robot0_gripper_qpos]' --repo_id=local/robomimic_lift_agentview64 \
	  --root=$(RM_PIXELS)/Lift
	MUJOCO_GL=egl $(VENV)/bin/membot eval-dropout --preset=cpu --robomimic='{Lift: $(RM_PIXELS)/Lift}' \
	  --robosuite_dropout=cameras --methods='[membot_lstm_partial10,memoryless_encoder]' --modes='[iid]' \
	  --obs_probs='[0.0,0.5,1.0]' --seeds='[0,1]' --episodes=10 --robosuite_horizon=200 --batch_size=32 \
  --train_steps=3000 \
	  --policy_overrides='{image_channels: [16,16,16]}' --output_dir=results/eval_dropout/robomimic_pixels \
	  --work_dir=outputs/eval_dropout/robomimic_pixels/cpu \
	  --selection_note='not tuned on a validation split (the MetaWorld pixel recipe at 3000 steps)'

# every tuned folder's targets.md (and selection.json's targets) from its own test episodes, by the current rules
render-targets: install
	$(PY) scripts/render_targets.py

# README.md's result tables, rendered from results/ (a test checks they agree)
readme: install
	$(PY) scripts/render_readme.py

# PRESET=demo | small (minutes) | cpu (the committed standard results: make results-standard) | full (docs/protocol.md's scale)
eval-dropout: install
	$(VENV)/bin/membot eval-dropout --preset=$${PRESET:-small} --protocol=$${PROTOCOL:-standard} $(ARGS)

# CKPT=path/or/repo TASK=push-v3 P=0.5 [ARGS='--total_env_steps=20000']
finetune: install
	$(VENV)/bin/membot finetune --policy.path=$${CKPT:?set CKPT=pretrained_model folder} --env.task=$${TASK:-push-v3} \
	  --env.dropout.p=$${P:-0.5} --demo_repo_id=$${DEMOS:-local/metaworld_standard} $(ARGS)

collect-metaworld: install
	$(VENV)/bin/membot collect metaworld --protocol=$${PROTOCOL:-standard} $(ARGS)

# two pytest workers (CI has two cores), one test file each at a time: a file's fixtures and its fixed ports stay in
# one process. TEST_WORKERS=1 runs them in this process.
TEST_WORKERS ?= 2
test: install
	$(PY) -m pytest -q --durations=15 $(if $(filter-out 1,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadfile)

test-slow: install
	$(PY) -m pytest -q -m slow

lint: install
	$(VENV)/bin/ruff check .

bench: bench-collect bench-render bench-train bench-eval bench-eval-robosuite bench-eval-robosuite-partial30 bench-robomimic bench-finetune bench-membot-train \
	bench-backends bench-gpu bench-pixels

bench-collect: install
	$(PY) bench/bench_collect.py

# results/bench_render: camera frames/s per MetaWorld camera and size, and collection with a camera vs states only
bench-render: install
	MUJOCO_GL=egl $(PY) bench/bench_render.py

bench-pixels: install
	MUJOCO_GL=egl $(PY) bench/bench_pixels.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

bench-train: install
	$(PY) bench/bench_train.py

bench-eval: install
	$(PY) bench/bench_eval.py --repeats 3

# robosuite Lift from a small scripted-demo dataset (recorded here when missing)
BENCH_LIFT = outputs/bench_eval_robosuite/lift
$(BENCH_LIFT)/meta/info.json: | install
	$(VENV)/bin/membot record robosuite --env_name=Lift --episodes=20 --valid_fraction=0 --output=$(BENCH_LIFT).hdf5
	$(VENV)/bin/membot convert robomimic $(BENCH_LIFT).hdf5 --repo_id=local/lift --root=$(BENCH_LIFT)
bench-eval-robosuite: install $(BENCH_LIFT)/meta/info.json
	$(PY) bench/bench_eval.py --robomimic $(BENCH_LIFT) --episodes 10 --num-envs 5 --repeats 3

# results/bench_eval_robosuite_partial30.*: the same with a 30-frame window (MEMBOT-LSTM (Partial-30), the row that
# Square and Can choose), whose LSTM reruns three times the frames at each step
bench-eval-robosuite-partial30: install $(BENCH_LIFT)/meta/info.json
	$(PY) bench/bench_eval.py --robomimic $(BENCH_LIFT) --episodes 10 --num-envs 5 --history-steps 30 --repeats 3

bench-robomimic: install
	$(PY) bench/bench_robomimic.py

bench-finetune: install
	$(PY) bench/bench_finetune.py

bench-membot-train: install
	$(PY) bench/bench_membot_train.py

# the small preset's sweep on the process pool (1 and 2 workers) and on Ray (2): results/bench_backends
bench-backends: install
	$(PY) bench/bench_backends.py

# pretraining and rollout throughput on CUDA when present (else the CPU) and the full preset's estimated cost:
# results/bench_gpu_<device>. On the CPU the timed steps are cut to keep it to minutes
bench-gpu: install
	if $(PY) -c "import sys, torch; sys.exit(not torch.cuda.is_available())"; then $(PY) bench/bench_gpu.py; \
	else $(PY) bench/bench_gpu.py --iters 3 --episodes 10; fi

# needs the cpu sweep's MEMBOT-LSTM checkpoint (make eval-dropout PRESET=cpu)
finetune-curves: install
	$(PY) scripts/finetune_curves.py

# the weak start's seed-0 runs carried on to 30,000 env steps (resumes finetune-curves' runs at 10,000)
finetune-curves-long: install
	$(PY) scripts/finetune_curves.py --starts weak --weak-variants sac bc_only --weak-seeds 0 --env-steps 30000 --evals 15 \
		--tasks drawer-close-v3 plate-slide-v3 --out results/finetune/long

# the weak start at p = 1.0 (no dropout), seed 0: the default (anchored) SAC against BC only
finetune-curves-p1: install
	$(PY) scripts/finetune_curves.py --starts weak --weak-probs 1.0 --weak-variants sac_bc bc_only --weak-seeds 0 \
		--out results/finetune/weak_p1

# FILE=path/to/robomimic.hdf5 [ARGS='--repo_id=local/x --filter_key=train']
convert-robomimic: install
	$(VENV)/bin/membot convert robomimic $${FILE:?set FILE=path/to/file.hdf5} $(ARGS)

# ENV=Lift|PickPlaceCan EPISODES=50
record-robosuite: install
	$(VENV)/bin/membot record robosuite --env_name=$${ENV:-Lift} --episodes=$${EPISODES:-50} \
	  --output=outputs/robomimic/$${ENV:-Lift}_scripted.hdf5 $(ARGS)
