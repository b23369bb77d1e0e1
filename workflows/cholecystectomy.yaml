# Laparoscopic cholecystectomy as a surgical process model: the seven Cholec80 phases.
# The robot works in the Calot-triangle phase: psm2 retracts the gallbladder and holds it while
# psm1 works between the tissue layers; every other step is the surgeon's (a hand-over point).
spm: 1
procedure:
  id: laparoscopic_cholecystectomy
  name: Laparoscopic cholecystectomy
  phases:
    - id: preparation
      name: Preparation
      subtasks:
        - id: port_placement
          name: Trocar and port placement
          performed_by: surgeon
        - id: dock_robot
          name: Dock the arms and insert the instruments
          performed_by: surgeon

    - id: calot_triangle_dissection
      name: Calot triangle dissection
      subtasks:
        - id: identify_calot
          name: Identify the Calot triangle and the dissection line
          performed_by: surgeon
        - use: lib/calot.yaml#retract_gallbladder
        - use: lib/calot.yaml#probe_tissue
        - id: inspect_critical_view
          name: Check the critical view of safety
          performed_by: surgeon
          after: [probe_tissue]

    - id: clipping_and_cutting
      name: Clipping and cutting
      subtasks:
        - id: clip_and_cut
          name: Clip and divide the cystic duct and artery
          performed_by: surgeon

    - id: gallbladder_dissection
      name: Gallbladder dissection
      subtasks:
        - id: dissect_gallbladder_bed
          name: Dissect the gallbladder from the liver bed
          performed_by: surgeon

    - id: gallbladder_packaging
      name: Gallbladder packaging
      subtasks:
        - id: bag_gallbladder
          name: Place the gallbladder in a retrieval bag
          performed_by: surgeon

    - id: cleaning_and_coagulation
      name: Cleaning and coagulation
      subtasks:
        - id: irrigate_and_coagulate
          name: Irrigate, aspirate and coagulate bleeding points
          performed_by: surgeon

    - id: gallbladder_retraction
      name: Gallbladder retraction
      subtasks:
        - id: extract_gallbladder
          name: Extract the bag through a port
          performed_by: surgeon

setup:
  backend: dry-run
  arms:
    psm1:                      # the dissector
      tool: large_needle_driver
      workspace:
        yaw_deg: [-60, 60]
        pitch_deg: [-45, 45]
        insertion_mm: [25, 200]
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}
      safe_stop: {jaw: keep, retreat: true, speed_mm_s: 10}
    psm2:                      # the retractor
      tool: large_needle_driver
      workspace:
        yaw_deg: [-60, 60]
        pitch_deg: [-45, 45]
        insertion_mm: [25, 200]
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}
      safe_stop: {jaw: open, retreat: true, speed_mm_s: 10}
  cameras:
    stereo:
      image_size_px: [640, 480]
      focal_px: 800
      baseline_mm: 5
  backends:
    dry-run:
      tracking_noise_mm: 0.05
