# Reusable pieces of the Calot-triangle phase. From a workflow in workflows/, use them with
#   - use: lib/calot.yaml#retract_gallbladder
#     with: {pull_mm: [0, 15, 10]}
# or the whole phase with
#   - use: lib/calot.yaml#calot_triangle_dissection
#     with: {retract_gallbladder: {pull_mm: [0, 15, 10]}}
# A 'use' path is relative to the file it is written in: inside this file, calot.yaml is this file.
spm: 1
subtasks:
  - id: retract_gallbladder
    name: Retract the gallbladder (fundus) to expose the Calot triangle
    type: retraction
    arm: psm2
    params:
      grasp_point_mm: [45, -15, -110]   # the top layer's edge, psm2 base frame
      pull_mm: [0, 8, 8]
      approach_offset_mm: 20
      speed_mm_s: 15
      pull_speed_mm_s: 5
      open_jaw_deg: 45

  - id: probe_tissue
    name: Probe the tissue between the layers (the dissector's elementary motion)
    type: sequence
    arm: psm1
    after: [retract_gallbladder]
    primitives:
      - move_to: {position_mm: [0, 0, -110], speed_mm_s: 10}
      - penetrate: {depth_mm: 3, speed_mm_s: 2}
      - open_jaw: {angle_deg: 45}
      - pull_out: {distance_mm: 6, speed_mm_s: 5}
      - close_jaw: {}
      - retreat: {speed_mm_s: 20}

phases:
  - id: calot_triangle_dissection
    name: Calot triangle dissection
    subtasks:
      - id: identify_calot
        name: Identify the Calot triangle
        performed_by: surgeon
      - use: calot.yaml#retract_gallbladder
      - use: calot.yaml#probe_tissue
