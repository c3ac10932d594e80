#!/usr/bin/env bash
# Every training run and evaluation behind docs/RESULTS.md, top to bottom on one GPU (H100 or H200).
# Trainings take 6-18 min each (300 steps of 1024 episodes); an evaluation 2-10 min (mostly compile).
# Outputs: runs/<name>/ (heads) and docs/results/<table>/<task>/<setting>/results.json; then
# `python experiments/report.py --results-md docs/RESULTS.md` rewrites RESULTS from them.
# The shipped bases (bcp_jax/assets/) are used as they are; scripts/make_default_bases.sh retrains them.
set -euo pipefail
cd "$(dirname "$0")/.."

# Main result (paper Tables 2, 9; Fig. 4): flow base, six tasks, the paper's config (configs/default.toml)
python train.py bcp --config configs/default.toml task=hang_ring out_dir=runs/main_hang_ring
python train.py bcp --config configs/default.toml task=peg_insert out_dir=runs/main_peg_insert
python train.py bcp --config configs/default.toml task=place_pad out_dir=runs/main_place_pad
python train.py bcp --config configs/default.toml task=press_buttons out_dir=runs/main_press_buttons
python train.py bcp --config configs/default.toml task=put_in_basket out_dir=runs/main_put_in_basket
python train.py bcp --config configs/default.toml task=stack_blocks out_dir=runs/main_stack_blocks
python eval.py compare --bcp-run runs/main_hang_ring --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/hang_ring/clean
python eval.py compare --bcp-run runs/main_hang_ring --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/hang_ring/randomized
python eval.py compare --bcp-run runs/main_peg_insert --tasks peg_insert --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/peg_insert/clean
python eval.py compare --bcp-run runs/main_peg_insert --tasks peg_insert --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/peg_insert/randomized
python eval.py compare --bcp-run runs/main_place_pad --tasks place_pad --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/place_pad/clean
python eval.py compare --bcp-run runs/main_place_pad --tasks place_pad --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/place_pad/randomized
python eval.py compare --bcp-run runs/main_press_buttons --tasks press_buttons --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/press_buttons/clean
python eval.py compare --bcp-run runs/main_press_buttons --tasks press_buttons --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/press_buttons/randomized
python eval.py compare --bcp-run runs/main_put_in_basket --tasks put_in_basket --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/put_in_basket/clean
python eval.py compare --bcp-run runs/main_put_in_basket --tasks put_in_basket --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/put_in_basket/randomized
python eval.py compare --bcp-run runs/main_stack_blocks --tasks stack_blocks --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/stack_blocks/clean
python eval.py compare --bcp-run runs/main_stack_blocks --tasks stack_blocks --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/main/stack_blocks/randomized

# Second held-out set (eval seed 2000): the selected-E table
python eval.py compare --bcp-run runs/main_hang_ring --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/main_seed2000/hang_ring/clean
python eval.py compare --bcp-run runs/main_peg_insert --tasks peg_insert --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/main_seed2000/peg_insert/clean
python eval.py compare --bcp-run runs/main_place_pad --tasks place_pad --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/main_seed2000/place_pad/clean
python eval.py compare --bcp-run runs/main_press_buttons --tasks press_buttons --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/main_seed2000/press_buttons/clean
python eval.py compare --bcp-run runs/main_put_in_basket --tasks put_in_basket --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/main_seed2000/put_in_basket/clean
python eval.py compare --bcp-run runs/main_stack_blocks --tasks stack_blocks --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/main_seed2000/stack_blocks/clean

# Another base (ACT): three tasks
python train.py bcp --config configs/default.toml task=hang_ring base_policy=act out_dir=runs/act_hang_ring
python train.py bcp --config configs/default.toml task=press_buttons base_policy=act out_dir=runs/act_press_buttons
python train.py bcp --config configs/default.toml task=put_in_basket base_policy=act out_dir=runs/act_put_in_basket
python eval.py compare --bcp-run runs/act_hang_ring --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/act/hang_ring/clean
python eval.py compare --bcp-run runs/act_hang_ring --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/act/hang_ring/randomized
python eval.py compare --bcp-run runs/act_press_buttons --tasks press_buttons --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/act/press_buttons/clean
python eval.py compare --bcp-run runs/act_press_buttons --tasks press_buttons --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/act/press_buttons/randomized
python eval.py compare --bcp-run runs/act_put_in_basket --tasks put_in_basket --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/act/put_in_basket/clean
python eval.py compare --bcp-run runs/act_put_in_basket --tasks put_in_basket --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,random,action_trigger,uncertainty,aac,bcp --out docs/results/act/put_in_basket/randomized
python eval.py compare --bcp-run runs/act_hang_ring --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/act_paper_hang_ring_seed2000/clean
python eval.py compare --bcp-run runs/act_hang_ring --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/act_paper_hang_ring_seed2000/randomized
python eval.py compare --bcp-run runs/act_press_buttons --tasks press_buttons --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/act_paper_press_buttons_seed2000/clean
python eval.py compare --bcp-run runs/act_press_buttons --tasks press_buttons --setting randomized --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/act_paper_press_buttons_seed2000/randomized
python eval.py compare --bcp-run runs/act_put_in_basket --tasks put_in_basket --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/act_paper_put_in_basket_seed2000/clean
python eval.py compare --bcp-run runs/act_put_in_basket --tasks put_in_basket --setting randomized --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-20,fixed-30,fixed-40,fixed-50,bcp --out docs/results/checks/act_paper_put_in_basket_seed2000/randomized

# Ablations (paper Tables 5, 8): flow hang_ring, one change each (configs/ablations/); the default row is runs/main_hang_ring
python train.py bcp --config configs/ablations/softmax_head.toml task=hang_ring out_dir=runs/abl_softmax_head
python train.py bcp --config configs/ablations/success_reward.toml task=hang_ring out_dir=runs/abl_success_reward
python train.py bcp --config configs/ablations/layers_1.toml task=hang_ring out_dir=runs/abl_layers_1
python train.py bcp --config configs/ablations/layers_4.toml task=hang_ring out_dir=runs/abl_layers_4
python train.py bcp --config configs/ablations/layers_6.toml task=hang_ring out_dir=runs/abl_layers_6
python train.py bcp --config configs/ablations/coarse_horizons.toml task=hang_ring out_dir=runs/abl_coarse_horizons
python train.py bcp --config configs/ablations/temperature_1_6.toml task=hang_ring out_dir=runs/abl_temperature_1_6
python train.py bcp --config configs/ablations/cosine_lr.toml task=hang_ring out_dir=runs/abl_cosine_lr
python eval.py compare --bcp-run runs/abl_softmax_head --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/softmax_head/hang_ring/clean
python eval.py compare --bcp-run runs/abl_softmax_head --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/softmax_head/hang_ring/randomized
python eval.py compare --bcp-run runs/abl_success_reward --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/success_reward/hang_ring/clean
python eval.py compare --bcp-run runs/abl_success_reward --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/success_reward/hang_ring/randomized
python eval.py compare --bcp-run runs/abl_layers_1 --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/layers_1/hang_ring/clean
python eval.py compare --bcp-run runs/abl_layers_1 --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/layers_1/hang_ring/randomized
python eval.py compare --bcp-run runs/abl_layers_4 --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/layers_4/hang_ring/clean
python eval.py compare --bcp-run runs/abl_layers_4 --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/layers_4/hang_ring/randomized
python eval.py compare --bcp-run runs/abl_layers_6 --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/layers_6/hang_ring/clean
python eval.py compare --bcp-run runs/abl_layers_6 --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/layers_6/hang_ring/randomized
python eval.py compare --bcp-run runs/abl_coarse_horizons --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/coarse_horizons/hang_ring/clean
python eval.py compare --bcp-run runs/abl_coarse_horizons --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/coarse_horizons/hang_ring/randomized
python eval.py compare --bcp-run runs/abl_temperature_1_6 --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/temperature_1_6/hang_ring/clean
python eval.py compare --bcp-run runs/abl_temperature_1_6 --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/temperature_1_6/hang_ring/randomized
python eval.py compare --bcp-run runs/abl_cosine_lr --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/cosine_lr/hang_ring/clean
python eval.py compare --bcp-run runs/abl_cosine_lr --tasks hang_ring --setting randomized --episodes 200 --batch-size 200 --seed 1000 --strategies fixed-50,bcp --out docs/results/ablations/cosine_lr/hang_ring/randomized
python eval.py compare --bcp-run runs/main_hang_ring --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-50,bcp --out docs/results/checks/table5_seed2000/main/hang_ring/clean
python eval.py compare --bcp-run runs/abl_softmax_head --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-50,bcp --out docs/results/checks/table5_seed2000/ablations/softmax_head/hang_ring/clean
python eval.py compare --bcp-run runs/abl_success_reward --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-50,bcp --out docs/results/checks/table5_seed2000/ablations/success_reward/hang_ring/clean
python eval.py compare --bcp-run runs/abl_layers_1 --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-50,bcp --out docs/results/checks/table5_seed2000/ablations/layers_1/hang_ring/clean
python eval.py compare --bcp-run runs/abl_layers_4 --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-50,bcp --out docs/results/checks/table5_seed2000/ablations/layers_4/hang_ring/clean
python eval.py compare --bcp-run runs/abl_layers_6 --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-50,bcp --out docs/results/checks/table5_seed2000/ablations/layers_6/hang_ring/clean
python eval.py compare --bcp-run runs/abl_coarse_horizons --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-50,bcp --out docs/results/checks/table5_seed2000/ablations/coarse_horizons/hang_ring/clean
python eval.py compare --bcp-run runs/abl_temperature_1_6 --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-50,bcp --out docs/results/checks/table5_seed2000/ablations/temperature_1_6/hang_ring/clean
python eval.py compare --bcp-run runs/abl_cosine_lr --tasks hang_ring --setting clean --episodes 200 --batch-size 200 --seed 2000 --strategies fixed-50,bcp --out docs/results/checks/table5_seed2000/ablations/cosine_lr/hang_ring/clean

# Phase shift (paper Table 1): the fixed-50 phase sweep of the flow base, and the base quality rows
python scripts/base_quality.py --policies flow act --episodes 200 --batch 400 --phases 1 5 10 15 20 25 30 35 40 45 50 --phase-episodes 200 --seed 1234 --out docs/results/base_quality

# Training curves, then RESULTS
python experiments/curves.py runs/main_hang_ring runs/main_peg_insert runs/main_place_pad runs/main_press_buttons runs/main_put_in_basket runs/main_stack_blocks runs/act_hang_ring runs/act_press_buttons runs/act_put_in_basket runs/abl_softmax_head runs/abl_success_reward runs/abl_layers_1 runs/abl_layers_4 runs/abl_layers_6 runs/abl_coarse_horizons runs/abl_temperature_1_6 runs/abl_cosine_lr --out docs/results/curves --keep docs/results/runs
python experiments/report.py --results-md docs/RESULTS.md
