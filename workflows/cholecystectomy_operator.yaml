# The Calot-triangle scenario with the surgeon at the console: the dissection line is marked on
# the live image at run time, not written here in pixels. Run it with
#   spm run workflows/cholecystectomy_operator.yaml --console
# and open the printed URL (it carries the run's token); spm run without --console refuses it.
# Laparoscopic cholecystectomy as a surgical process model: the seven Cholec80 phases.
# The robot works in the Calot-triangle phase: psm2 retracts the gallbladder and holds it while
# psm1 dissects bluntly between the tissue layers (Elek, Nagy et al. 2017) until the duct is
# exposed; every other step is the surgeon's (a hand-over point).
spm: 1
procedure:
  id: laparoscopic_cholecystectomy_operator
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
          with: {grasp_point_mm: operator}   # the surgeon clicks it on the console
        - id: dissect_calot_triangle
          name: Blunt dissection along the line between the two layers until the duct is exposed
          type: blunt_dissection
          arm: psm1
          after: [retract_gallbladder]
          params:
            retractor: retract_gallbladder
            camera: stereo
            line: operator             # the surgeon marks it on the console, on the first frame
            approach_offset_mm: 40
            penetration_depth_mm: 3
            penetration_speed_mm_s: 2
            jaw_open_deg: 50              # the paper's range: 40-50 deg
            pull_out_mm: 6
            pull_out_speed_mm_s: 5
            speed_mm_s: 20
            target_depth_mm: 5            # the duct lies 5 mm deep; stereo under-reads a groove by 0-1 mm, so this is conservative
            exposed_fraction: 0.85
            max_iterations: 80
            timeout_s: 3000
            depth_range_mm: [290, 420]
        - id: inspect_critical_view
          name: Check the critical view of safety
          performed_by: surgeon
          after: [dissect_calot_triangle]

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
      safe_stop: {jaw: close, withdraw_mm: 10, retreat: true, speed_mm_s: 10}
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
    stereo:                    # the paper's rig: two 640x480 cameras, 50 mm apart, ~350 mm away
      image_size_px: [640, 480]
      focal_px: 1200
      baseline_mm: 50
  backends:
    dry-run:
      tracking_noise_mm: 0.05
    dvrk:                      # the robot over ROS 1; try it with: spm dvrk-sim --scene workflows/cholecystectomy.yaml
      dvrk_version: "2.2"      # 2.2+: *_cp are PoseStamped (2.0/2.1: TransformStamped)
      arms:
        psm1: {namespace: /PSM1}
        psm2: {namespace: /PSM2}
      home: false              # the arms must already be ENABLED and homed (dVRK console)
      watchdog_max_age_s: 0.05
      nice: -10                # scheduling priority while connected (root / CAP_SYS_NICE; best effort)
      cameras:
        stereo:                # rectified images (stereo_image_proc) and their CameraInfo
          left_topic: /stereo/left/image_rect_color
          right_topic: /stereo/right/image_rect_color
          left_info_topic: /stereo/left/camera_info
          right_info_topic: /stereo/right/camera_info
  scene:                       # what the simulated camera sees, and where the arms stand
    phantom:
      texture: tissue
      rotation_deg: 0
      distance_mm: 350
      line: {start_mm: [-30, 0], end_mm: [30, 0]}
      groove_depth_mm: 2
      seed: 7
    arms:
      psm1: {position_mm: [45, -30, 230], rpy_deg: [180, 0, 0]}
      psm2: {position_mm: [-55, -30, 240], rpy_deg: [180, 0, 0]}
