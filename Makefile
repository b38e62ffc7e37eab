# destine: the two commands a fresh machine needs are `make run` and `make test`.
# Both install what is missing (idempotently) first.

VENV   ?= .venv
PYTHON ?= python3
STAMP  := $(VENV)/.installed
CARGO  ?= cargo

.PHONY: setup build run test bench harvest train train-cpu2 train-people train-signals train-crossings train-people2 people2-mix train-people-radius train-full-mix train-signals-turns train-roadway train-more train-more3 train-more6 train-cf train-r8 train-r10 train-r11 train-r12 size-study ablation ablation-seeds eval clean-venv

# SUMO 1.28.0 (official eclipse-sumo wheel), traci, sumolib into a project-local venv.
setup: $(STAMP)

$(STAMP): requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --disable-pip-version-check -q -r requirements.txt
	$(VENV)/bin/python -c "import sumolib, traci, sys; print('python side ready:', sys.version.split()[0])"
	touch $@

build: setup
	$(CARGO) build --workspace

# The main job: the smoke suite closed-loop with the best predictor the
# project has, recordings and summaries into recordings/.
MAIN_PREDICTOR ?= destine
run: build
	$(CARGO) run -- suite scenarios/suites/smoke.toml --out recordings --predictor $(MAIN_PREDICTOR)

# Every test of the workspace, against a real sumo.
test: setup
	$(CARGO) test --workspace

bench: setup
	$(CARGO) run -- bench sumo scenarios/grid4/scenario.toml

# --- Data, training and evaluation (not part of CI; see README "Results") ---
# Datasets are regenerated, never committed. `make harvest` builds the 32
# procedural networks (scenarios/procedural.sh, into .gen/), fetches the
# RESCO networks (tools/fetch_resco.sh, into .resco/) and harvests the
# train_big / val_big / test_big suites (whole networks apart) at a 2 s
# stride into $(DATA)/{train,val,test}.
DATA ?= runs/ds
STRIDE_S ?= 2
HARVESTED := $(DATA)/.harvested
harvest: $(HARVESTED)
$(HARVESTED): | build
	scenarios/procedural.sh
	tools/fetch_resco.sh
	for s in train val test; do \
	  $(CARGO) run -q -- harvest scenarios/suites/$${s}_big.toml --out $(DATA)/$$s --stride-s $(STRIDE_S) \
	    --jobs 2 --quiet --summary $(DATA)/$$s.json || exit 1; \
	done
	touch $@

# The issue-13 model (PredictorConfig::cpu2 with TrainConfig::for_preset("cpu2"))
# on the harvest above; resumes from the checkpoint in $(CPU2_OUT) when a
# session ended mid-run (samples are read from the binary cache
# $(DATA)/*/.destine-cache after the first start), then open loop on the test split.
CPU2_OUT ?= runs/cpu2
CPU2_EPOCHS ?= 12
train-cpu2: harvest
	$(CARGO) run -- train --train $(DATA)/train --val $(DATA)/val --preset cpu2 \
	  --epochs $(CPU2_EPOCHS) --batch-size 4 --seed 42 --out $(CPU2_OUT) --resume
	$(CARGO) run -q -- eval --data $(DATA)/test --predictor destine \
	  --weights $(CPU2_OUT)/best.safetensors --json $(CPU2_OUT)/test.json
	cp $(CPU2_OUT)/best.safetensors predictor/weights/destine_cpu2.safetensors
	cp $(CPU2_OUT)/best.config.json predictor/weights/destine_cpu2.config.json

# Issue #16: the cpu2 weights fine-tuned on people (`--init`: their config,
# no teacher forcing, a quarter of the learning rate) on the people_ft
# suites (two pedestrian networks plus 13 vehicle networks against
# forgetting; validation on a third pedestrian network), then shipped as
# destine_cpu2p (the default until session 12).
PEOPLE ?= runs/ped
PEOPLE_OUT ?= runs/ped_ft
train-people: build
	scenarios/procedural.sh p33_ped_grid p34_ped_spider p35_ped_rand p01_grid_tls p02_grid_act \
	  p03_grid_rbl p04_grid_stop p05_grid_prio p06_grid_wide p11_spider_a4 p12_spider_a5 p17_rand_sparse \
	  p20_rand_tls p25_rbt_3arm p30_art_grid
	for s in train val; do \
	  test -f $(PEOPLE)/$$s.json || $(CARGO) run -q -- harvest scenarios/suites/people_ft_$$s.toml \
	    --out $(PEOPLE)/$$s --stride-s 2 --jobs 2 --quiet --summary $(PEOPLE)/$$s.json || exit 1; \
	done
	$(CARGO) run -- train --train $(PEOPLE)/train --val $(PEOPLE)/val --preset cpu2 \
	  --init predictor/weights/destine_cpu2.safetensors --epochs 4 --batch-size 4 --seed 42 \
	  --out $(PEOPLE_OUT) --resume
	cp $(PEOPLE_OUT)/best.safetensors predictor/weights/destine_cpu2p.safetensors
	cp $(PEOPLE_OUT)/best.config.json predictor/weights/destine_cpu2p.config.json

# Issue #13: destine_cpu2p given the lanes' traffic-light states
# (`--lane-signals`: its lane embedding grows by zero weights for them, so the
# fine-tune starts from cpu2p's predictions), fine-tuned on the train_big
# harvest (which has people since issue #16); shipped as destine_cpu2ps
# (predictor/weights/README.md: the file there is epoch 1 of this run).
SIGNALS_OUT ?= runs/cpu3
train-signals: harvest
	$(CARGO) run -- train --train $(DATA)/train --val $(DATA)/val --preset cpu2 \
	  --init predictor/weights/destine_cpu2p.safetensors --lane-signals --epochs 5 --batch-size 4 \
	  --seed 42 --out $(SIGNALS_OUT) --resume
	cp $(SIGNALS_OUT)/best.safetensors predictor/weights/destine_cpu2ps.safetensors
	cp $(SIGNALS_OUT)/best.config.json predictor/weights/destine_cpu2ps.config.json

# Issue #16: destine_cpu2p shown the pedestrian crossings among its lane
# vectors (`--lane-crossings`: the input width is unchanged, so the fine-tune
# starts from cpu2p's exact predictions), fine-tuned on the train_big harvest.
CROSSINGS_OUT ?= runs/cpu2pc
train-crossings: harvest
	$(CARGO) run -- train --train $(DATA)/train --val $(DATA)/val --preset cpu2 \
	  --init predictor/weights/destine_cpu2p.safetensors --lane-crossings --epochs 3 --batch-size 4 \
	  --seed 42 --out $(CROSSINGS_OUT) --resume

# Issue #16, session 12: the crossings model above fine-tuned further where
# cars meet people: the six people networks p36-p41 (people2_ft_train,
# seeds 1-3), the p33/p34 windows of the train harvest and, against
# forgetting, every third of its other windows (tools/mix_windows.sh links
# them into one folder); validation on the val harvest as before. Shipped
# as the default destine_cpu2pp (the file is epoch 0 of this run).
PEOPLE2 ?= runs/ds/train_people2
PEOPLE2_MIX ?= runs/ds/train_people2_mix
PEOPLE2_OUT ?= runs/cpu2pp
people2-mix: harvest
	scenarios/procedural.sh p36_ped_grid_act p37_ped_grid_prio p38_ped_rand_tls p39_ped_spider_tls \
	  p40_ped_grid_busy p41_ped_rbl
	test -f $(PEOPLE2).json || $(CARGO) run -q -- harvest scenarios/suites/people2_ft_train.toml \
	  --out $(PEOPLE2) --stride-s 2 --jobs 2 --quiet --summary $(PEOPLE2).json
	test -d $(PEOPLE2_MIX) || tools/mix_windows.sh $(PEOPLE2_MIX) $(PEOPLE2) $(DATA)/train:3 \
	  '$(DATA)/train:1:^p33_|^p34_'

train-people2: train-crossings people2-mix
	$(CARGO) run -- train --train $(PEOPLE2_MIX) --val $(DATA)/val --preset cpu2 \
	  --init $(CROSSINGS_OUT)/best.safetensors --lane-crossings --epochs 3 --batch-size 4 \
	  --seed 42 --out $(PEOPLE2_OUT) --resume
	cp $(PEOPLE2_OUT)/best.safetensors predictor/weights/destine_cpu2pp.safetensors
	cp $(PEOPLE2_OUT)/best.config.json predictor/weights/destine_cpu2pp.config.json

# Issue #16, session 13: destine_cpu2pp fine-tuned on the same mix with
# vehicles seeing pedestrians as neighbours only within 10 m
# (pedestrian_neighbor_radius_m). Shipped as the default destine_cpu2pn.
RADIUS_OUT ?= runs/cpu2pn
train-people-radius: people2-mix
	$(CARGO) run -- train --train $(PEOPLE2_MIX) --val $(DATA)/val --preset cpu2 \
	  --init predictor/weights/destine_cpu2pp.safetensors --pedestrian-neighbor-radius-m 10 \
	  --epochs 2 --batch-size 4 --seed 43 --out $(RADIUS_OUT) --resume
	cp $(RADIUS_OUT)/best.safetensors predictor/weights/destine_cpu2pn.safetensors
	cp $(RADIUS_OUT)/best.config.json predictor/weights/destine_cpu2pn.config.json

# Issue #13, session 18: destine_cpu2pn trained on toward convergence, on
# every window of the train harvest plus the people2 networks' third seed
# (FULL_MIX, 10,300 windows), at a quarter of cpu2's learning rate without
# teacher forcing: 3 epochs (one cosine), then extended to 6 (--resume; the
# cosine over 6 goes on from half the rate). Shipped as destine_cpu2pf.
FULL_MIX ?= runs/ds/train_full_mix
FULL_OUT ?= runs/cpu2pf
train-full-mix: people2-mix
	test -d $(FULL_MIX) || tools/mix_windows.sh $(FULL_MIX) $(DATA)/train $(PEOPLE2)
	for e in 3 6; do \
	  $(CARGO) run -- train --train $(FULL_MIX) --val $(DATA)/val --preset cpu2 \
	    --init predictor/weights/destine_cpu2pn.safetensors --epochs $$e --batch-size 4 \
	    --seed 44 --out $(FULL_OUT) --resume || exit 1; \
	done
	cp $(FULL_OUT)/best.safetensors predictor/weights/destine_cpu2pf.safetensors
	cp $(FULL_OUT)/best.config.json predictor/weights/destine_cpu2pf.config.json

# Issue #13, session 19: destine_cpu2pf given the lanes' traffic-light states
# (--lane-signals, zero-initialized) and fine-tuned on FULL_MIX for 3 epochs
# (runs/cpu2pfs), then with the agents whose truth turns, U-turns or ends
# 5 m sideways weighing twice in the loss (--manoeuvre-loss-weight 2), 3
# more epochs. Shipped as destine_cpu2pfm.
SIGNALS_FULL_OUT ?= runs/cpu2pfs
TURNS_OUT ?= runs/cpu2pfm
train-signals-turns: train-full-mix
	RAYON_NUM_THREADS=1 $(CARGO) run -- train --train $(FULL_MIX) --val $(DATA)/val --preset cpu2 \
	  --init predictor/weights/destine_cpu2pf.safetensors --lane-signals --epochs 3 --batch-size 4 \
	  --seed 45 --out $(SIGNALS_FULL_OUT) --resume
	RAYON_NUM_THREADS=1 $(CARGO) run -- train --train $(FULL_MIX) --val $(DATA)/val --preset cpu2 \
	  --init $(SIGNALS_FULL_OUT)/best.safetensors --manoeuvre-loss-weight 2 --epochs 3 --batch-size 4 \
	  --seed 47 --out $(TURNS_OUT) --resume
	cp $(TURNS_OUT)/best.safetensors predictor/weights/destine_cpu2pfm.safetensors
	cp $(TURNS_OUT)/best.config.json predictor/weights/destine_cpu2pfm.config.json

# Issues #13 and #16, session 20: destine_cpu2pfm with manoeuvres weighing 4x
# (3 epochs, runs/cpu2pfm4), then with vehicles shown only the pedestrians on
# the roadway (--pedestrians-on-roadway: on crossings and vehicle lanes, not
# on sidewalks or walking areas) and manoeuvres at 3x, 2 epochs, and the same
# again for 3 epochs. Shipped as destine_cpu2pfr.
TURNS4_OUT ?= runs/cpu2pfm4
ROADWAY_OUT ?= runs/cpu2pfr
ROADWAY2_OUT ?= runs/cpu2pfr2
train-roadway: train-signals-turns
	RAYON_NUM_THREADS=1 $(CARGO) run -- train --train $(FULL_MIX) --val $(DATA)/val --preset cpu2 \
	  --init predictor/weights/destine_cpu2pfm.safetensors --manoeuvre-loss-weight 4 --epochs 3 \
	  --batch-size 4 --seed 49 --out $(TURNS4_OUT) --resume
	RAYON_NUM_THREADS=1 $(CARGO) run -- train --train $(FULL_MIX) --val $(DATA)/val --preset cpu2 \
	  --init $(TURNS4_OUT)/best.safetensors --pedestrians-on-roadway --manoeuvre-loss-weight 3 \
	  --epochs 2 --batch-size 4 --seed 51 --out $(ROADWAY_OUT) --resume
	RAYON_NUM_THREADS=1 $(CARGO) run -- train --train $(FULL_MIX) --val $(DATA)/val --preset cpu2 \
	  --init $(ROADWAY_OUT)/best.safetensors --pedestrians-on-roadway --manoeuvre-loss-weight 3 \
	  --epochs 3 --batch-size 4 --seed 53 --out $(ROADWAY2_OUT) --resume
	cp $(ROADWAY2_OUT)/best.safetensors predictor/weights/destine_cpu2pfr.safetensors
	cp $(ROADWAY2_OUT)/best.config.json predictor/weights/destine_cpu2pfr.config.json

# Issue #13, session 21: destine_cpu2pfr one more round on FULL_MIX
# (runs/cpu2pfr3), then 35 more training networks (scenarios/procedural.sh
# p42..p76; suites train_more, 19 networks, and train_more2, 16, seeds 1-2:
# 3914 + 3296 windows): 3 epochs with the first 19 added to FULL_MIX
# (FULL_MIX2, 14,214 windows; runs/cpu2pfx), then 3 with all 35 (FULL_MIX3,
# 17,510; runs/cpu2pfy). Shipped as destine_cpu2pfx.
# $(call harvest_suites,S1 S2 ...[,STRIDE]): harvest scenarios/suites/S.toml
# into $(DATA)/S at a STRIDE s stride (default 2), each unless its summary
# $(DATA)/S.json exists.
harvest_suites = for s in $(1); do \
	  test -f $(DATA)/$$s.json || $(CARGO) run -q -- harvest scenarios/suites/$$s.toml \
	    --out $(DATA)/$$s --stride-s $(or $(2),2) --jobs 2 --quiet --summary $(DATA)/$$s.json || exit 1; \
	done
MORE ?= $(DATA)/train_more
MORE2 ?= $(DATA)/train_more2
FULL_MIX2 ?= runs/ds/train_full_mix2
FULL_MIX3 ?= runs/ds/train_full_mix3
ROADWAY3_OUT ?= runs/cpu2pfr3
MORE_OUT ?= runs/cpu2pfx
MORE2_OUT ?= runs/cpu2pfy
MORE_TRAIN = RAYON_NUM_THREADS=1 $(CARGO) run -- train --val $(DATA)/val --preset cpu2 \
  --pedestrians-on-roadway --manoeuvre-loss-weight 3 --batch-size 4 --resume
train-more: train-roadway
	scenarios/procedural.sh
	$(call harvest_suites,train_more train_more2)
	test -d $(FULL_MIX2) || tools/mix_windows.sh $(FULL_MIX2) $(FULL_MIX) $(MORE)
	test -d $(FULL_MIX3) || tools/mix_windows.sh $(FULL_MIX3) $(FULL_MIX2) $(MORE2)
	$(MORE_TRAIN) --train $(FULL_MIX) --init $(ROADWAY2_OUT)/best.safetensors --epochs 3 --seed 55 --out $(ROADWAY3_OUT)
	$(MORE_TRAIN) --train $(FULL_MIX2) --init $(ROADWAY3_OUT)/best.safetensors --epochs 3 --seed 63 --out $(MORE_OUT)
	$(MORE_TRAIN) --train $(FULL_MIX3) --init $(MORE_OUT)/best.safetensors --epochs 3 --seed 67 --out $(MORE2_OUT)
	cp $(MORE2_OUT)/best.safetensors predictor/weights/destine_cpu2pfx.safetensors
	cp $(MORE2_OUT)/best.config.json predictor/weights/destine_cpu2pfx.config.json

# Issue #13, session 22: 48 more training networks (procedural.sh p77..p124,
# suites train_more3..train_more5, 16 each, seeds 1-2) and more real
# geometry (RESCO cologne8 and arterial4x4 later in their hour: suites
# train_late and train_late2). Round 1: the first 32 and the late runs
# added to FULL_MIX3 (FULL_MIX4, 25,878 windows), 3 epochs from
# destine_cpu2pfx (runs/cpu2pfy) into runs/cpu2pfz; round 2: train_more5
# added too (FULL_MIX5, 29,174), 2 epochs into runs/cpu2pfz2.
MORE3_SUITES ?= train_more3 train_more4 train_late train_late2
MORE5_SUITES ?= train_more5
FULL_MIX4 ?= runs/ds/train_full_mix4
FULL_MIX5 ?= runs/ds/train_full_mix5
MORE3_OUT ?= runs/cpu2pfz
MORE5_OUT ?= runs/cpu2pfz2
train-more3: train-more
	scenarios/procedural.sh
	$(call harvest_suites,$(MORE3_SUITES) $(MORE5_SUITES))
	test -d $(FULL_MIX4) || tools/mix_windows.sh $(FULL_MIX4) $(FULL_MIX3) $(addprefix $(DATA)/,$(MORE3_SUITES))
	test -d $(FULL_MIX5) || tools/mix_windows.sh $(FULL_MIX5) $(FULL_MIX4) $(addprefix $(DATA)/,$(MORE5_SUITES))
	$(MORE_TRAIN) --train $(FULL_MIX4) --init $(MORE2_OUT)/best.safetensors --epochs 3 --seed 71 --out $(MORE3_OUT)
	$(MORE_TRAIN) --train $(FULL_MIX5) --init $(MORE3_OUT)/best.safetensors --epochs 2 --seed 73 --out $(MORE5_OUT)
	cp $(MORE5_OUT)/best.safetensors predictor/weights/destine_cpu2pfz.safetensors
	cp $(MORE5_OUT)/best.config.json predictor/weights/destine_cpu2pfz.config.json

# Issue #13, session 23: training reads its samples from the cache per
# batch (1.6 GB instead of ~16 GB), so the data grows again: 48 more
# procedural networks (p125..p172, suites train_more6..8) and real geometry
# 10 and 50 min into the hour (train_late3, train_late4), each folder its
# own --train (no mix folder, no second cache of FULL_MIX5's windows).
# Round 3: 2 epochs on 40,838 windows from destine_cpu2pfz (runs/cpu2pfz2)
# into runs/cpu2pg (val K=6 0.421 -> 0.409). Round 3b (run beside it on
# the other core): 48 more (p173..p220, suites train_more9..11) too, 50,726
# windows of 221 networks, 2 epochs from the same start into runs/cpu2pgb
# (0.404). Round 4: 1 more epoch over those from round 3b into runs/cpu2pgc
# (0.400): the default destine_cpu2pg.
MORE6_SUITES ?= train_more6 train_more7 train_more8 train_late3 train_late4
MORE9_SUITES ?= train_more9 train_more10 train_more11
MORE6_OUT ?= runs/cpu2pg
MORE9_OUT ?= runs/cpu2pgb
MORE10_OUT ?= runs/cpu2pgc
MORE9_TRAIN_DIRS = $(FULL_MIX5) $(addprefix $(DATA)/,$(MORE6_SUITES) $(MORE9_SUITES))
train-more6: train-more3
	scenarios/procedural.sh
	$(call harvest_suites,$(MORE6_SUITES) $(MORE9_SUITES))
	$(MORE_TRAIN) --train $(FULL_MIX5) $(addprefix $(DATA)/,$(MORE6_SUITES)) \
	  --init $(MORE5_OUT)/best.safetensors --epochs 2 --seed 79 --out $(MORE6_OUT)
	$(MORE_TRAIN) --train $(MORE9_TRAIN_DIRS) \
	  --init $(MORE5_OUT)/best.safetensors --epochs 2 --seed 83 --out $(MORE9_OUT)
	$(MORE_TRAIN) --train $(MORE9_TRAIN_DIRS) \
	  --init $(MORE9_OUT)/best.safetensors --epochs 1 --seed 89 --out $(MORE10_OUT)
	cp $(MORE10_OUT)/best.safetensors predictor/weights/destine_cpu2pg.safetensors
	cp $(MORE10_OUT)/best.config.json predictor/weights/destine_cpu2pg.config.json

# Issue #13, session 24: more real demand and other car-following models.
# train_late5: RESCO cologne8 over its whole hour, six more seeds, at a 6 s
# stride (3300 windows). train_cf1: 16 training networks re-demanded with
# every driver profile split over Krauss, IDM, EIDM and ACC (procedural.sh
# p221..p236, 3296 windows); train_late6: train_late5's cologne8 so (p241,
# 3300). Round 5 (from destine_cpu2pg, runs/cpu2pgc): 1 epoch with
# train_late5 added into runs/cpu2ph; beside it round 5b, with the real
# demand weighing more (train_late5 three times, train_late3 and 4 twice)
# into runs/cpu2phb. Round 6: the car-following data added, 1 epoch each,
# from round 5 into runs/cpu2pi and from round 5b (real demand and the
# car-following data twice) into runs/cpu2pib. Round 7: 1 more epoch from
# round 6 on its data into runs/cpu2pic (val K=6 0.400 -> 0.383, best on
# val): the default destine_cpu2pi.
LATE5_SUITES ?= train_late5 train_late6
CF_SUITES ?= train_cf1
ROUND5_OUT ?= runs/cpu2ph
ROUND5B_OUT ?= runs/cpu2phb
ROUND6_OUT ?= runs/cpu2pi
ROUND6B_OUT ?= runs/cpu2pib
ROUND7_OUT ?= runs/cpu2pic
REAL_MORE = $(addprefix $(DATA)/,train_late5 train_late5 train_late3 train_late4)
CF_DIRS = $(addprefix $(DATA)/,train_cf1 train_late6)
train-cf: train-more6
	scenarios/procedural.sh
	$(call harvest_suites,$(CF_SUITES))
	$(call harvest_suites,$(LATE5_SUITES),6)
	$(MORE_TRAIN) --train $(MORE9_TRAIN_DIRS) $(DATA)/train_late5 \
	  --init $(MORE10_OUT)/best.safetensors --epochs 1 --seed 97 --out $(ROUND5_OUT)
	$(MORE_TRAIN) --train $(MORE9_TRAIN_DIRS) $(DATA)/train_late5 $(REAL_MORE) \
	  --init $(MORE10_OUT)/best.safetensors --epochs 1 --seed 101 --out $(ROUND5B_OUT)
	$(MORE_TRAIN) --train $(MORE9_TRAIN_DIRS) $(DATA)/train_late5 $(CF_DIRS) \
	  --init $(ROUND5_OUT)/best.safetensors --epochs 1 --seed 103 --out $(ROUND6_OUT)
	$(MORE_TRAIN) --train $(MORE9_TRAIN_DIRS) $(DATA)/train_late5 $(REAL_MORE) $(CF_DIRS) $(CF_DIRS) \
	  --init $(ROUND5B_OUT)/best.safetensors --epochs 1 --seed 107 --out $(ROUND6B_OUT)
	$(MORE_TRAIN) --train $(MORE9_TRAIN_DIRS) $(DATA)/train_late5 $(CF_DIRS) \
	  --init $(ROUND6_OUT)/best.safetensors --epochs 1 --seed 109 --out $(ROUND7_OUT)
	cp $(ROUND7_OUT)/best.safetensors predictor/weights/destine_cpu2pi.safetensors
	cp $(ROUND7_OUT)/best.config.json predictor/weights/destine_cpu2pi.config.json

# Session 25: round 8, 1 more epoch from round 7 on round 6's data
# (runs/cpu2pj, seed 113; val K=6 0.383 -> 0.380), and round 8b beside it
# with the car-following data twice (runs/cpu2pjb, seed 117; 0.382). Chosen
# by val: round 8, the default destine_cpu2pj (its modes lane-snapped at
# inference, `--lane-snap-m`, default 2.5 m).
ROUND8_OUT ?= runs/cpu2pj
ROUND8B_OUT ?= runs/cpu2pjb
train-r8: train-cf
	$(MORE_TRAIN) --train $(MORE9_TRAIN_DIRS) $(DATA)/train_late5 $(CF_DIRS) \
	  --init $(ROUND7_OUT)/best.safetensors --epochs 1 --seed 113 --out $(ROUND8_OUT)
	$(MORE_TRAIN) --train $(MORE9_TRAIN_DIRS) $(DATA)/train_late5 $(CF_DIRS) $(CF_DIRS) \
	  --init $(ROUND7_OUT)/best.safetensors --epochs 1 --seed 117 --out $(ROUND8B_OUT)
	cp $(ROUND8_OUT)/best.safetensors predictor/weights/destine_cpu2pj.safetensors
	cp $(ROUND8_OUT)/best.config.json predictor/weights/destine_cpu2pj.config.json

# Session 26: round 9, 1 more epoch from round 8 on the same data
# (runs/cpu2pk, seed 127; val K=6 0.380 -> 0.375), and round 9b beside it
# with the manoeuvres weighing 5 instead of 3 (runs/cpu2pkb, seed 131;
# 0.378). Round 10: 1 more epoch from round 9, seeds 137 and 139 side by
# side (runs/cpu2pl, 0.369; runs/cpu2plb, 0.371). Chosen by val: round 10,
# the default destine_cpu2pl.
ROUND8_DIRS = $(MORE9_TRAIN_DIRS) $(DATA)/train_late5 $(CF_DIRS)
ROUND9_OUT ?= runs/cpu2pk
ROUND9B_OUT ?= runs/cpu2pkb
ROUND10_OUT ?= runs/cpu2pl
ROUND10B_OUT ?= runs/cpu2plb
train-r10: train-r8
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND8_OUT)/best.safetensors --epochs 1 --seed 127 \
	  --out $(ROUND9_OUT)
	$(subst --manoeuvre-loss-weight 3,--manoeuvre-loss-weight 5,$(MORE_TRAIN)) --train $(ROUND8_DIRS) \
	  --init $(ROUND8_OUT)/best.safetensors --epochs 1 --seed 131 --out $(ROUND9B_OUT)
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND9_OUT)/best.safetensors --epochs 1 --seed 137 \
	  --out $(ROUND10_OUT)
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND9_OUT)/best.safetensors --epochs 1 --seed 139 \
	  --out $(ROUND10B_OUT)
	cp $(ROUND10_OUT)/best.safetensors predictor/weights/destine_cpu2pl.safetensors
	cp $(ROUND10_OUT)/best.config.json predictor/weights/destine_cpu2pl.config.json

# Session 27: round 11, 1 more epoch from round 10 on the same data, at the
# fine-tune's rate (runs/cpu2pm, seed 149; val K=6 0.369 -> 0.367) and at
# twice it (runs/cpu2pmb, seed 151, --learning-rate-factor 0.5; 0.365),
# side by side. Chosen by val: round 11b (destine_cpu2pmb).
ROUND11_OUT ?= runs/cpu2pm
ROUND11B_OUT ?= runs/cpu2pmb
train-r11: train-r10
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND10_OUT)/best.safetensors --epochs 1 --seed 149 \
	  --out $(ROUND11_OUT)
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND10_OUT)/best.safetensors --epochs 1 --seed 151 \
	  --learning-rate-factor 0.5 --out $(ROUND11B_OUT)
	cp $(ROUND11B_OUT)/best.safetensors predictor/weights/destine_cpu2pmb.safetensors
	cp $(ROUND11B_OUT)/best.config.json predictor/weights/destine_cpu2pmb.config.json

# Session 27: round 12, 1 more epoch from round 11b at its rate (runs/cpu2po,
# seed 167, --learning-rate-factor 0.5; val K=6 0.365 -> 0.359): the default
# destine_cpu2po.
ROUND12_OUT ?= runs/cpu2po
train-r12: train-r11
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND11B_OUT)/best.safetensors --epochs 1 --seed 167 \
	  --learning-rate-factor 0.5 --out $(ROUND12_OUT)
	cp $(ROUND12_OUT)/best.safetensors predictor/weights/destine_cpu2po.safetensors
	cp $(ROUND12_OUT)/best.config.json predictor/weights/destine_cpu2po.config.json

# Session 28: round 13, 1 more epoch from round 12 on the same data at x0.5
# (runs/cpu2pq, seed 173) and x0.75 (runs/cpu2pr, seed 179) side by side;
# val K=6 0.359 -> 0.352 both, round 13b (cpu2pr) by the fourth digit.
ROUND13_OUT ?= runs/cpu2pq
ROUND13B_OUT ?= runs/cpu2pr
train-r13: train-r12
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND12_OUT)/best.safetensors --epochs 1 --seed 173 \
	  --learning-rate-factor 0.5 --out $(ROUND13_OUT)
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND12_OUT)/best.safetensors --epochs 1 --seed 179 \
	  --learning-rate-factor 0.75 --out $(ROUND13B_OUT)

# Session 28: round 14, 1 more epoch from round 13b at x0.75 (runs/cpu2pt,
# seed 181; val K=6 0.352 -> 0.346) and at x1 (runs/cpu2pu, seed 191;
# 0.348), side by side: the default destine_cpu2pt.
ROUND14_OUT ?= runs/cpu2pt
ROUND14B_OUT ?= runs/cpu2pu
train-r14: train-r13
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND13B_OUT)/best.safetensors --epochs 1 --seed 181 \
	  --learning-rate-factor 0.75 --out $(ROUND14_OUT)
	$(MORE_TRAIN) --train $(ROUND8_DIRS) --init $(ROUND13B_OUT)/best.safetensors --epochs 1 --seed 191 \
	  --learning-rate-factor 1 --out $(ROUND14B_OUT)
	cp $(ROUND14_OUT)/best.safetensors predictor/weights/destine_cpu2pt.safetensors
	cp $(ROUND14_OUT)/best.config.json predictor/weights/destine_cpu2pt.config.json

# Session 29: round 15, 1 epoch from round 14 with the sixteen fast training
# networks of train_fast1 added (63,918 windows), at x0.75 (runs/cpu2pw,
# seed 197; val K=6 0.346 -> 0.342, the default destine_cpu2pw) and x0.5
# (runs/cpu2px, seed 199; 0.343) side by side. The fast
# validation networks of val_fast are harvested too: `destine eval --data
# $(DATA)/val_fast` joins the trainer's val in choosing (val_big has no lane
# faster than 50 km/h).
ROUND15_DIRS = $(ROUND8_DIRS) $(DATA)/train_fast1
ROUND15_OUT ?= runs/cpu2pw
ROUND15B_OUT ?= runs/cpu2px
train-r15: train-r14
	scenarios/procedural.sh
	$(call harvest_suites,train_fast1 val_fast)
	$(MORE_TRAIN) --train $(ROUND15_DIRS) --init $(ROUND14_OUT)/best.safetensors --epochs 1 --seed 197 \
	  --learning-rate-factor 0.75 --out $(ROUND15_OUT)
	$(MORE_TRAIN) --train $(ROUND15_DIRS) --init $(ROUND14_OUT)/best.safetensors --epochs 1 --seed 199 \
	  --learning-rate-factor 0.5 --out $(ROUND15B_OUT)
	cp $(ROUND15_OUT)/best.safetensors predictor/weights/destine_cpu2pw.safetensors
	cp $(ROUND15_OUT)/best.config.json predictor/weights/destine_cpu2pw.config.json

# Issue #13's size study (session 14): the cpu2 and mid presets from scratch
# on the same data, recipe and seed, 3 epochs each, one thread each side by
# side; then both scored on the validation and test splits.
SIZE_EPOCHS ?= 3
size-study: harvest
	for p in cpu2 mid; do \
	  RAYON_NUM_THREADS=1 $(CARGO) run -q -- train --train $(DATA)/train --val $(DATA)/val --preset $$p \
	    --epochs $(SIZE_EPOCHS) --batch-size 4 --seed 42 --out runs/size_$$p --resume & \
	done; wait
	for p in cpu2 mid; do for s in val test; do \
	  $(CARGO) run -q -- eval --data $(DATA)/$$s --predictor destine \
	    --weights runs/size_$$p/best.safetensors --json runs/size_$$p/$$s.json || exit 1; \
	done; done

# The weights shipped before issue #13 (predictor/weights/README.md): the cpu
# preset on the six small training networks at a 5 s stride.
SMALL ?= runs/ds-small
train: build
	for s in train val; do \
	  $(CARGO) run -q -- harvest scenarios/suites/$$s.toml --out $(SMALL)/$$s --jobs 2 --quiet \
	    --summary $(SMALL)/$$s.json || exit 1; \
	done
	$(CARGO) run -- train --train $(SMALL)/train --val $(SMALL)/val --preset cpu \
	  --epochs 12 --batch-size 4 --seed 42 --out runs/cpu --resume
	cp runs/cpu/best.safetensors predictor/weights/destine_cpu.safetensors
	cp runs/cpu/best.config.json predictor/weights/destine_cpu.config.json

# Paper Table III (traj, goal, goal+wp, full) and Table IV (learned-goal)
# at a size that fits the machine: ABLATION_LIMIT training windows (evenly
# spaced), ABLATION_EPOCHS epochs each, on the cpu2 preset.
# ABLATION_SEED and ABLATION_OUT rerun it under another seed.
ABLATION ?= traj goal goal+wp full learned-goal
ABLATION_SEED ?= 42
ABLATION_OUT ?= runs/ablation
ABLATION_LIMIT ?= 2000
ABLATION_EPOCHS ?= 6
# Training folder and extra `destine train` flags of the ablation (session 22
# ran it on the shipped model's data and inputs: ABLATION_TRAIN=$(FULL_MIX3)
# ABLATION_LIMIT=4000 ABLATION_FLAGS="$(SHIPPED_INPUTS)").
ABLATION_TRAIN ?= $(DATA)/train
ABLATION_FLAGS ?=
SHIPPED_INPUTS = --lane-signals --lane-crossings --pedestrians-on-roadway --manoeuvre-loss-weight 3
ablation: harvest
	for v in $(ABLATION); do \
	  $(CARGO) run -q -- train --train $(ABLATION_TRAIN) --val $(DATA)/val --preset cpu2 --variant $$v $(ABLATION_FLAGS) \
	    --limit $(ABLATION_LIMIT) --epochs $(ABLATION_EPOCHS) --batch-size 4 --seed $(ABLATION_SEED) \
	    --out $(ABLATION_OUT)/$$v --resume || exit 1; \
	  $(CARGO) run -q -- eval --data $(DATA)/test --predictor destine \
	    --weights $(ABLATION_OUT)/$$v/best.safetensors --json $(ABLATION_OUT)/$$v/test.json || exit 1; \
	done

# The same ablation under two seeds side by side, one thread each, variant
# by variant (so that an interrupted run leaves whole pairs); the second
# seed starts a few minutes after the first, which writes the sample cache.
ABLATION_SEEDS ?= 42 7
ABLATION_SEEDS_OUT ?= runs/ablation2
ablation-seeds: harvest
	mkdir -p $(ABLATION_SEEDS_OUT)
	wait_s=240; for v in $(ABLATION); do \
	  delay=0; for s in $(ABLATION_SEEDS); do \
	    (sleep $$delay; RAYON_NUM_THREADS=1 $(CARGO) run -q -- train --train $(ABLATION_TRAIN) --val $(DATA)/val \
	      --preset cpu2 --variant $$v $(ABLATION_FLAGS) --limit $(ABLATION_LIMIT) --epochs $(ABLATION_EPOCHS) --batch-size 4 \
	      --seed $$s --out $(ABLATION_SEEDS_OUT)/s$$s/$$v --resume > $(ABLATION_SEEDS_OUT)/s$$s-$$v.log 2>&1 && \
	     RAYON_NUM_THREADS=1 $(CARGO) run -q -- eval --data $(DATA)/test --predictor destine \
	      --weights $(ABLATION_SEEDS_OUT)/s$$s/$$v/best.safetensors \
	      --json $(ABLATION_SEEDS_OUT)/s$$s/$$v/test.json) & \
	    delay=$$((delay + wait_s)); \
	  done; wait; wait_s=0; \
	  for s in $(ABLATION_SEEDS); do test -f $(ABLATION_SEEDS_OUT)/s$$s/$$v/test.json || exit 1; done; \
	done

# Open loop on the test split: the baselines and the shipped weights.
eval: harvest
	mkdir -p runs/eval
	for p in cv ctrv physics6 destine; do \
	  $(CARGO) run -q -- eval --data $(DATA)/test --predictor $$p --json runs/eval/$$p.json || exit 1; \
	done

clean-venv:
	rm -rf $(VENV)
