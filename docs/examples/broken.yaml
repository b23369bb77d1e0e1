# A workflow with three mistakes, for the README's tour: `spm validate` lists all three.
spm: 1
procedure:
  id: broken_example
  phases:
    - id: retraction_and_probe
      subtasks:
        - id: hold_tissue
          type: retractoin                       # a typo of retraction
          arm: psm2
          params: {grasp_point_mm: [10, -5, -120], pull_mm: [0, 12, 8]}
        - id: probe
          type: sequence
          arm: psm1
          primitives:
            - move_to: {position_mm: [0, 0, -110], speed_mm_s: 10}
            - open_jaw: {angle_dg: 40}            # angle_deg
            - move_to: {position_mm: [0, 10, -100], speed_mm_s: 100}   # psm1 allows 30 mm/s
            - retreat: {}
setup:
  backend: dry-run
  arms:
    psm1:
      tool: large_needle_driver
      workspace: {yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [25, 200]}
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}
    psm2:
      tool: large_needle_driver
      workspace: {yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [25, 200]}
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}
