# Camera rig of every CBC robot: four pinhole cameras looking out at yaw 0, 90,
# 180 and 270 degrees (body frame robot_<i>/base_link: x forward, y left, z up),
# optical axes horizontal.  The simulator renders with it; the stitcher builds its
# panorama remap from it; detections get their bearing from it.
#
# Intrinsics in pixels (OpenCV convention: u right, v down, origin at the
# top-left pixel corner, principal point cx, cy).  Lengths in metres.
# `profiles` scale the rig: `paper` is the robot experiment (4 x 320x640),
# `cpu` a light rig for this 2-core machine and for CI.  On a real robot, copy
# this file, put the calibrated intrinsics under `cameras[k].intrinsics` (they
# override the profile) and the real image topics under `topic`.

profiles:
  paper:
    intrinsics: {width_px: 640, height_px: 320, fx_px: 268.5, fy_px: 268.5, cx_px: 320.0, cy_px: 160.0}
    panorama: {width_px: 2048, height_px: 320, wrap_px: 32}
    attention_input: {width_px: 416, height_px: 48}
  cpu:
    intrinsics: {width_px: 192, height_px: 96, fx_px: 80.5, fy_px: 80.5, cx_px: 96.0, cy_px: 48.0}
    panorama: {width_px: 512, height_px: 96, wrap_px: 16}
    attention_input: {width_px: 272, height_px: 48}

# Camera centre height above the floor (m) and its offset from the robot centre.
cameras:
  - name: camera_0
    topic: camera_0/image_raw
    yaw_deg: 0.0
    mount_xyz_m: [0.0, 0.0, 0.2]
  - name: camera_1
    topic: camera_1/image_raw
    yaw_deg: 90.0
    mount_xyz_m: [0.0, 0.0, 0.2]
  - name: camera_2
    topic: camera_2/image_raw
    yaw_deg: 180.0
    mount_xyz_m: [0.0, 0.0, 0.2]
  - name: camera_3
    topic: camera_3/image_raw
    yaw_deg: 270.0
    mount_xyz_m: [0.0, 0.0, 0.2]
