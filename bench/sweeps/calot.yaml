# The Calot-triangle scenario (workflows/cholecystectomy.yaml) over randomised phantoms, as a sweep:
#   spm sweep bench/sweeps/calot.yaml -o runs/sweep-calot              # 36 samples, all cores
#   spm sweep bench/sweeps/calot.yaml -o runs/sweep-calot --limit 6    # the first 6 of the same draw
#   spm sweep bench/sweeps/calot.yaml -o runs/sweep-calot200 --samples 200   # make sweep
# Each sample: a texture in turn (three procedural ones, three held-out photographs), a rotation in
# [0, 60) deg and a distance in [300, 450) mm by Latin hypercube, its own phantom and engine seeds;
# the surgeon's clicks are the true line's ends in the left image plus uniform +-3 px noise; the
# stereo search range follows the distance ([d - 60, d + 70] mm) and so do the arm mounts (z shifted
# by d - 350 mm: with the workflow's fixed mounts psm1's RCM is 220+ mm in front of the phantom at
# 450 mm, beyond its 200 mm of insertion). Measured: success, iterations, every dissection's
# distance from the true line (goal: within 2 mm), the duct's true exposure at the end.
sweep: 1
workflow: ../../workflows/cholecystectomy.yaml
backend: dry-run
seed: 2017
samples: 36
vary:
  texture:
    path: setup.scene.phantom.texture
    cycle: [tissue, kraft, checkerboard, "photo:porcine_opencas", "photo:grass", "photo:retina"]
  rotation_deg: {path: setup.scene.phantom.rotation_deg, uniform: [0, 60], stratified: true, round: 1}
  distance_mm: {path: setup.scene.phantom.distance_mm, uniform: [300, 450], stratified: true, round: 1}
  phantom_seed: {path: setup.scene.phantom.seed, integers: [1, 10000]}
  seed: {integers: [1, 10000]}
  click_noise_px: {uniform: [-3, 3], shape: [2, 2]}
derive:
  - fn: line_clicks
    with: {subtask: dissect_calot_triangle, noise_px: $click_noise_px}
  - fn: around
    with: {path: subtasks.dissect_calot_triangle.params.depth_range_mm, value: $distance_mm, below: 60, above: 70}
  - fn: shift
    with:
      paths: [setup.scene.arms.psm1.position_mm.2, setup.scene.arms.psm2.position_mm.2]
      value: $distance_mm
      reference: 350
measure:
  - fn: phantom_truth
    with: {arm: psm1, duct_depth_mm: 5, exposed_fraction: 0.85}
report:
  factors: [texture, rotation_deg, distance_mm]
  error: line_mm
  error_goal: 2.0
  against: [rotation_deg, distance_mm]
  worst: 10
