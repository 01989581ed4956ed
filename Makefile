# Fresh-machine entry points: `make demo` runs the main job, `make test` runs the tests.
# Both create / refresh the virtual environment in .venv themselves.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv demo test test-fast bench clean models figure6 ukf-fit

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m metrics.demo --out out/demo

test: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -n 2 -q tests

test-fast: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -n 2 -q -m "not slow" tests

bench: $(STAMP)
	$(PY) benchmarks/generate.py
	$(PY) benchmarks/raster.py
	$(PY) benchmarks/tracker.py
	$(PY) benchmarks/closed_loop.py --fmnet models/fmnet_pedestrian

clean:
	rm -rf $(VENV) out .cache

# Re-train the checkpoints shipped in models/ (provenance: models/README.md), two runs at a time
# on one CPU thread each (faster than one two-thread run: docs/results/benchmarks.md). ~60 min on
# 2 cores. Each FMNet trains 12,000 iterations, the learning rate x0.3 at 4,000 and 8,000 (so the
# last quarter runs at the rate of the third before it), validating every 400 on 4,096 seed-2
# samples: 7 points in the last quarter resolve the plateau verdict (predictor.plateau). Actor
# boxes are drawn at least 2 px and lights 4 px across (as the `cpu` study's 64 px rasters: at
# 0.94 m/px a walker is smaller than a pixel). models/README.md has the curves and verdicts.
SHIP_DATA := out/ship_data
SHIP_RUNS := out/ship_runs
SHIP_CACHE := out/ship_raster_cache
SHIP_TRAIN := -m predictor.train --data $(SHIP_DATA) --arch fmnet --fusion spatial --raster-size 64 \
    --iterations 12000 --batch 32 --lr 1e-3 --lr-decay 0.3 --lr-decays-per-run 3 --stride 5 \
    --val-seeds 2 --test-seeds 3 --val-every 400 --val-max-samples 4096 --workers 0 --seed 0 \
    --raster-min-box-px 2 --raster-min-tl-px 4 --raster-cache $(SHIP_CACHE) --no-progress
.PHONY: ship-data ship-pedestrian ship-bicycle ship-bicycle-no-tl ship-social-lstm ship-export
ship-data: $(STAMP)
	# --overwrite: out/ship_data is this target's own folder; shards of an older world (other
	# scenario settings) are replaced instead of stopping the build
	$(PY) -m sim.generate --scenario urban_grid --seeds 0 1 2 3 --duration 300 --out $(SHIP_DATA) --workers 2 \
	    --overwrite
ship-pedestrian: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) $(SHIP_TRAIN) --actor-type pedestrian --raster paper --overwrite \
	    --out $(SHIP_RUNS)/fmnet_pedestrian
ship-bicycle: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) $(SHIP_TRAIN) --actor-type bicycle --raster paper --overwrite \
	    --out $(SHIP_RUNS)/fmnet_bicycle
ship-bicycle-no-tl: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) $(SHIP_TRAIN) --actor-type bicycle --raster no_traffic_lights --overwrite \
	    --out $(SHIP_RUNS)/fmnet_bicycle_no_tl
ship-social-lstm: $(STAMP)
	rm -rf $(SHIP_RUNS)/social_lstm
	OMP_NUM_THREADS=1 $(PY) -m predictor.baselines.social_lstm --data $(SHIP_DATA) --train-seeds 0 1 \
	    --val-seeds 2 --val-max-windows 8000 --epochs 30 --max-windows 10000 --bucket --keep-best --patience 4 \
	    --lr-schedule plateau --seed 0 --out $(SHIP_RUNS)/social_lstm
models: $(STAMP)
	$(MAKE) ship-data
	$(MAKE) -j2 ship-pedestrian ship-bicycle
	$(MAKE) -j2 ship-bicycle-no-tl ship-social-lstm
	$(MAKE) ship-export
ship-export: $(STAMP)
	for t in pedestrian bicycle; do \
	    mkdir -p models/fmnet_$$t && \
	    $(PY) -c "from predictor.models.checkpoint import export_checkpoint as e; \
	        e('$(SHIP_RUNS)/fmnet_$$t/best.pt', 'models/fmnet_$$t/best.pt')" && \
	    cp $(SHIP_RUNS)/fmnet_$$t/run.json $(SHIP_RUNS)/fmnet_$$t/metrics.jsonl \
	        $(SHIP_RUNS)/fmnet_$$t/loss_curve.png models/fmnet_$$t/ || exit 1; \
	done
	mkdir -p models/ablations/fmnet_bicycle_no_tl
	$(PY) -c "from predictor.models.checkpoint import export_checkpoint as e; \
	    e('$(SHIP_RUNS)/fmnet_bicycle_no_tl/best.pt', 'models/ablations/fmnet_bicycle_no_tl/best.pt')"
	cp $(SHIP_RUNS)/fmnet_bicycle_no_tl/run.json $(SHIP_RUNS)/fmnet_bicycle_no_tl/metrics.jsonl \
	    $(SHIP_RUNS)/fmnet_bicycle_no_tl/loss_curve.png models/ablations/fmnet_bicycle_no_tl/
	mkdir -p models/social_lstm
	cp $(SHIP_RUNS)/social_lstm/model.pt $(SHIP_RUNS)/social_lstm/config.json \
	    $(SHIP_RUNS)/social_lstm/metrics.jsonl models/social_lstm/
	$(PY) -m predictor.train_curves --runs $(SHIP_RUNS)/fmnet_pedestrian --labels "FMNet pedestrian" \
	    --out models/val_curve_pedestrian.png --title "Shipped pedestrian FMNet: validation ADE (urban_grid seed 2)"
	$(PY) -m predictor.train_curves --runs $(SHIP_RUNS)/fmnet_bicycle $(SHIP_RUNS)/fmnet_bicycle_no_tl \
	    --labels "FMNet bicycle" "FMNet bicycle, no traffic lights" --out models/val_curve_bicycle.png \
	    --title "Shipped bicycle FMNets: validation ADE (urban_grid seed 2)"
	$(PY) -m predictor.train_curves --runs $(SHIP_RUNS)/social_lstm --labels "Social-LSTM" \
	    --out models/val_curve_social_lstm.png --title "Shipped Social-LSTM: validation ADE (urban_grid seed 2)"

# The paper's Figure 6 (docs/results/figure6.md): full vs no-traffic-light bicycle model at red
# onsets on eight held-out 300 s urban_grid shards. ~5 min on 2 cores.
FIG6_DATA := out/fig6_data
figure6: $(STAMP)
	$(PY) -m sim.generate --scenario urban_grid --seeds 50 51 52 53 54 55 56 57 --duration 300 \
	    --out $(FIG6_DATA) --workers 2 --overwrite
	OMP_NUM_THREADS=1 $(PY) -m metrics.figure6 --data $(FIG6_DATA) --png docs/figures/figure6.png \
	    --rrd docs/figures/figure6.rrd --md docs/results/figure6.md

# The UKF rollout's decay time constants (docs/results/ukf_fit.md, predictor.baselines.ukf_rollout.DECAY):
# fitted on the study's validation seed (2) of its three training scenarios, 300 s each. ~8 min on 2 cores.
UKF_DATA := out/ukf_data
ukf-fit: $(STAMP)
	for s in urban_grid midblock spider; do \
	    $(PY) -m sim.generate --scenario $$s --seeds 2 --duration 300 --out $(UKF_DATA) --workers 1 \
	        --overwrite --no-progress || exit 1; \
	done
	$(PY) -m predictor.baselines.ukf_fit --data $(UKF_DATA) --val-seeds 2 --stride 10 --out docs/results
