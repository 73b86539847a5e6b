# insta_dm_prepare end to end on miniature datasets in their real formats: a KITTI raw tree (three
# drives of three frames, written by the tool's synthetic-kitti-raw, then given a hand-written
# calibration in KITTI's syntax, a split file, an Eigen test list and a standing-still OXTS packet),
# KITTI ground-truth depth, and a Cityscapes tree; the layout, cam.txt against hand-computed
# intrinsics, the summary, --force, and a clear message for each kind of bad input. With
# -DSYNTH=insta_dm_synth: preparing the synthetic KITTI raw tree gives insta_dm_synth's images and
# cam.txt, byte for byte.
#   cmake -DPREPARE=path/to/insta_dm_prepare [-DSYNTH=path/to/insta_dm_synth] -DWORK=scratch -P prepare_cli_test.cmake
if(NOT PREPARE OR NOT WORK)
  message(FATAL_ERROR "usage: cmake -DPREPARE=... [-DSYNTH=...] -DWORK=... -P prepare_cli_test.cmake")
endif()
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})

include(${CMAKE_CURRENT_LIST_DIR}/../cli_helpers.cmake)

function(expect_text path text)
  file(READ ${path} got)
  if(NOT got STREQUAL text)
    message(FATAL_ERROR "${path}:\n${got}\nexpected:\n${text}")
  endif()
endfunction()
# The width and height in a PNG's IHDR chunk (bytes 16-23, big-endian).
function(expect_png_size path w h)
  file(READ ${path} hex OFFSET 16 LIMIT 8 HEX)
  string(SUBSTRING ${hex} 0 8 hw)
  string(SUBSTRING ${hex} 8 8 hh)
  math(EXPR gw "0x${hw}")
  math(EXPR gh "0x${hh}")
  if(NOT gw EQUAL w OR NOT gh EQUAL h)
    message(FATAL_ERROR "${path} is ${gw} x ${gh}, expected ${w} x ${h}")
  endif()
endfunction()
function(expect_npy_shape path shape)
  file(STRINGS ${path} header LIMIT_COUNT 1 REGEX "shape")
  if(NOT header MATCHES "'descr': '<f4'.*'shape': \\(${shape}\\)")
    message(FATAL_ERROR "${path}: header '${header}', expected float32 of shape (${shape})")
  endif()
endfunction()

# ---------------------------------------------------------------------------------------------
# A miniature KITTI raw tree.
set(raw ${WORK}/raw)
set(date ${raw}/2000_01_01)
set(mini --width 64 --height 32 --frames 3 --objects 2 --seed 5 --velodyne-stride 4)
run(0 ${PREPARE} synthetic-kitti-raw --output ${raw} --scenes 3 ${mini})
foreach(d 1 2 3)
  set(drive ${date}/2000_01_01_drive_000${d}_sync)
  foreach(f image_02/data/0000000002.png velodyne_points/data/0000000002.bin oxts/data/0000000002.txt)
    expect_file(${drive}/${f})
  endforeach()
endforeach()
run(1 ${PREPARE} synthetic-kitti-raw --output ${raw} --scenes 1 ${mini})
expect_err("not empty.*--force" "writing into a non-empty folder")
run(0 ${PREPARE} synthetic-kitti-raw --output ${WORK}/raw_force --scenes 1 --width 32 --height 16 --frames 1 -q)
run(0 ${PREPARE} synthetic-kitti-raw --output ${WORK}/raw_force --scenes 1 --width 48 --height 16 --frames 1 --force)
expect_png_size(${WORK}/raw_force/2000_01_01/2000_01_01_drive_0001_sync/image_02/data/0000000000.png 48 16)

# The calibration in KITTI's syntax (the first lines of a real calib_cam_to_cam.txt, then hand-picked
# numbers for camera 2: fx = fy = 50, cx = 31.5, cy = 15.5 at 64 x 32).
set(cam_to_cam [=[calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
S_rect_00: 6.400000e+01 3.200000e+01
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
S_rect_02: 6.400000e+01 3.200000e+01
P_rect_02: 5.000000e+01 0.000000e+00 3.150000e+01 2.974000e+00 0.000000e+00 5.000000e+01 1.550000e+01 -1.500000e-02 0.000000e+00 0.000000e+00 1.000000e+00 2.750000e-03
]=])
file(WRITE ${date}/calib_cam_to_cam.txt "${cam_to_cam}")
file(WRITE ${WORK}/split.txt "# drive split\n2000_01_01_drive_0001_sync train\n2000_01_01_drive_0002 val\n2000_01_01/2000_01_01_drive_0003_sync\n")
file(WRITE ${WORK}/test_files.txt "2000_01_01/2000_01_01_drive_0003_sync 0000000001 l\n")  # monodepth2's format
# Drive 1 stands still at frame 1: OXTS vf = vl = 0.
string(REPEAT "0 " 29 zeros)
file(WRITE ${date}/2000_01_01_drive_0001_sync/oxts/data/0000000001.txt "${zeros}0\n")

set(out ${WORK}/kitti)
run(0 ${PREPARE} kitti --raw ${raw} --output ${out} --width 32 --height 16 --cameras 2 --split ${WORK}/split.txt
    --test-scenes ${WORK}/test_files.txt --min-speed 1 --min-frames 2 --depth)
expect_err("2 scenes \\(1 train, 1 val\\), 5 frames, 1 static frames dropped, 5 depth maps" "the summary")
expect_err("1 drives excluded as test scenes" "the excluded test scene")
expect_text(${out}/train.txt "2000_01_01_drive_0001_sync_02\n")
expect_text(${out}/val.txt "2000_01_01_drive_0002_sync_02\n")
set(s1 ${out}/image/2000_01_01_drive_0001_sync_02)
expect_file(${s1}/0000001.png)
expect_no_file(${s1}/0000002.png)  # frames 0 and 2 kept, renumbered 0 and 1
expect_no_file(${out}/image/2000_01_01_drive_0003_sync_02)
expect_png_size(${s1}/0000000.png 32 16)
# scale_intrinsics by 1/2 with centre-aligned pixels: f' = f/2, c' = (c + 1/2)/2 - 1/2.
expect_text(${s1}/cam.txt "25 0 15.5\n0 25 7.5\n0 0 1\n")
expect_npy_shape(${out}/depth/2000_01_01_drive_0001_sync_02/0000001.npy "32, 64")  # full resolution

run(1 ${PREPARE} kitti --raw ${raw} --output ${out} --cameras 2)
expect_err("'.*kitti' exists and is not empty: nothing written \\(use --force" "an existing output")
run(0 ${PREPARE} kitti --raw ${raw} --output ${out} --width 32 --height 16 --force)  # cameras 2,3 by default
expect_err("image_03.*skipped" "a missing right camera")
expect_err("3 scenes \\(3 train, 0 val\\), 9 frames" "the summary without a split")

# Bad input: each named in the message, with the line where there is one.
string(REPLACE "P_rect_02: " "P_rect_02 " broken "${cam_to_cam}")
file(WRITE ${date}/calib_cam_to_cam.txt "${broken}")
run(1 ${PREPARE} kitti --raw ${raw} --output ${WORK}/bad1 --width 32 --height 16 --cameras 2)
expect_err("calib_cam_to_cam.txt' line 8: expected 'key: values'" "a calibration line without ':'")
string(REPLACE "P_rect_02: 5.000000e+01 " "P_rect_02: " short "${cam_to_cam}")
file(WRITE ${date}/calib_cam_to_cam.txt "${short}")
run(1 ${PREPARE} kitti --raw ${raw} --output ${WORK}/bad2 --cameras 2)
expect_err("line 8: 'P_rect_02' must hold 12 numbers, got 11" "a short projection matrix")
file(WRITE ${date}/calib_cam_to_cam.txt "${cam_to_cam}")
file(WRITE ${date}/2000_01_01_drive_0002_sync/velodyne_points/data/0000000000.bin "0123456789abcdefX")
run(1 ${PREPARE} kitti --raw ${raw} --output ${WORK}/bad3 --cameras 2 --depth)
expect_err("drive_0002_sync/velodyne_points/data/0000000000.bin': 17 bytes is not a whole number of points" "a truncated scan")
file(RENAME ${date}/calib_velo_to_cam.txt ${WORK}/velo.txt)
run(1 ${PREPARE} kitti --raw ${raw} --output ${WORK}/bad4 --cameras 2 --depth)
expect_err("cannot open '.*calib_velo_to_cam.txt'" "a missing calibration file")
file(RENAME ${WORK}/velo.txt ${date}/calib_velo_to_cam.txt)
file(WRITE ${WORK}/bad_split.txt "2000_01_01_drive_0001 train\n2000_01_01_drive_0002 test\n")
run(1 ${PREPARE} kitti --raw ${raw} --output ${WORK}/bad5 --split ${WORK}/bad_split.txt)
expect_err("bad_split.txt' line 2: the split must be 'train' or 'val', got 'test'" "a bad split label")
run(1 ${PREPARE} kitti --raw ${WORK}/nothing --output ${WORK}/bad6)
expect_err("nothing' is not a folder" "a missing raw root")
file(RENAME ${date}/2000_01_01_drive_0002_sync/oxts/data/0000000002.txt ${WORK}/oxts.txt)
run(1 ${PREPARE} kitti --raw ${raw} --output ${WORK}/bad7 --cameras 2 --min-speed 0.5)
expect_err("cannot open '.*drive_0002_sync/oxts/data/0000000002.txt'" "a missing OXTS packet with --min-speed")
file(RENAME ${WORK}/oxts.txt ${date}/2000_01_01_drive_0002_sync/oxts/data/0000000002.txt)
file(WRITE ${date}/2000_01_01_drive_0003_sync/oxts/data/0000000000.txt "1 2 3\n")
run(1 ${PREPARE} kitti --raw ${raw} --output ${WORK}/bad8 --cameras 2 --min-speed 0.5)
expect_err("drive_0003_sync/oxts/data/0000000000.txt' line 1: holds 3 numbers, expected 30" "a malformed OXTS packet")
foreach(n 1 2 3 4 5 6 7 8)
  expect_no_file(${WORK}/bad${n}/train.txt)
endforeach()
run(2 ${PREPARE} kitti --raw ${raw} --output ${WORK}/bad9 --filter cubic)
expect_err("--filter" "an unknown filter")

# ---------------------------------------------------------------------------------------------
# Ground-truth depth of listed frames, both list formats.
file(WRITE ${date}/2000_01_01_drive_0002_sync/velodyne_points/data/0000000000.bin "")  # an empty scan: all 0
file(WRITE ${WORK}/eigen.txt "2000_01_01/2000_01_01_drive_0002_sync 0 l\n\n2000_01_01/2000_01_01_drive_0001_sync/image_02/data/0000000000.png\n")
run(0 ${PREPARE} kitti-depth --raw ${raw} --files ${WORK}/eigen.txt --output ${WORK}/gt)
expect_npy_shape(${WORK}/gt/000000.npy "32, 64")
expect_npy_shape(${WORK}/gt/000001.npy "32, 64")
expect_text(${WORK}/gt/files.txt "000000.npy 2000_01_01_drive_0002_sync/image_02/data/0000000000\n000001.npy 2000_01_01_drive_0001_sync/image_02/data/0000000000\n")
file(WRITE ${WORK}/eigen_bad.txt "2000_01_01/2000_01_01_drive_0002_sync 1 l\n2000_01_01/2000_01_01_drive_0009_sync 1 l\n")
run(1 ${PREPARE} kitti-depth --raw ${raw} --files ${WORK}/eigen_bad.txt --output ${WORK}/gt2)
expect_err("eigen_bad.txt' line 2: drive 2000_01_01_drive_0009 is not under" "an unknown drive")
file(WRITE ${WORK}/eigen_bad.txt "2000_01_01/2000_01_01_drive_0002_sync 1 x\n")
run(1 ${PREPARE} kitti-depth --raw ${raw} --files ${WORK}/eigen_bad.txt --output ${WORK}/gt3)
expect_err("line 1: the side must be 'l' or 'r'" "a bad side")

# On a tree whose calibration matches its scans (the exporter's): the points of a 4-pixel grid at the
# rendered depth land exactly on the grid (values: tests/test_kitti_raw.cpp), nothing elsewhere.
run(0 ${PREPARE} synthetic-kitti-raw --output ${WORK}/raw3 --scenes 1 --frames 1 --width 64 --height 32 --velodyne-stride 4 -q)
file(WRITE ${WORK}/one.txt "2000_01_01/2000_01_01_drive_0001_sync 0 l\n")
run(0 ${PREPARE} kitti-depth --raw ${WORK}/raw3 --files ${WORK}/one.txt --output ${WORK}/gt3d -q)
file(READ ${WORK}/gt3d/000000.npy hex OFFSET 128 HEX)  # npy 1.0: a 128-byte header here, then 32 x 64 float32
string(LENGTH "${hex}" n)
if(NOT n EQUAL 16384)
  message(FATAL_ERROR "000000.npy holds ${n} hex digits of data, expected 16384 (32 x 64 float32)")
endif()
set(on_grid 0)
set(off_grid 0)
foreach(i RANGE 0 2047)
  math(EXPR at "${i} * 8")
  string(SUBSTRING "${hex}" ${at} 8 word)
  if(NOT word STREQUAL "00000000")
    math(EXPR u "${i} % 64")
    math(EXPR v "${i} / 64")
    math(EXPR grid "(${u} % 4) + (${v} % 4)")
    if(grid EQUAL 0)
      math(EXPR on_grid "${on_grid} + 1")
    else()
      math(EXPR off_grid "${off_grid} + 1")
    endif()
  endif()
endforeach()
if(on_grid LESS 64 OR NOT off_grid EQUAL 0)
  message(FATAL_ERROR "depth of the exported tree: ${on_grid} grid pixels set (of 128), ${off_grid} others (expected 0)")
endif()
message(STATUS "kitti-depth of the exported tree: ${on_grid} of 128 grid pixels set, none elsewhere")

# ---------------------------------------------------------------------------------------------
# A miniature Cityscapes tree: the synthetic frames (64 x 32) as two sequences, a camera file each.
set(cs ${WORK}/cityscapes)
set(src ${date}/2000_01_01_drive_0001_sync/image_02/data)
foreach(i 0 1 2)
  file(MAKE_DIRECTORY ${cs}/leftImg8bit_sequence/train/aachen ${cs}/leftImg8bit_sequence/val/frankfurt)
  file(COPY_FILE ${src}/000000000${i}.png ${cs}/leftImg8bit_sequence/train/aachen/aachen_000000_00000${i}_leftImg8bit.png)
  file(COPY_FILE ${src}/000000000${i}.png ${cs}/leftImg8bit_sequence/val/frankfurt/frankfurt_000001_00001${i}_leftImg8bit.png)
endforeach()
set(camera_json [=[{
    "extrinsic": {"baseline": 0.209313, "pitch": 0.038, "roll": 0.0, "x": 1.7, "y": 0.1, "yaw": -0.0195, "z": 1.22},
    "intrinsic": {"fx": 100.0, "fy": 110.0, "u0": 31.5, "v0": 12.0}
}
]=])
file(WRITE ${cs}/camera/train/aachen/aachen_000000_000019_camera.json "${camera_json}")
run(1 ${PREPARE} cityscapes --root ${cs} --output ${WORK}/cs_bad --width 32 --height 12 --crop-bottom 8)
expect_err("no 'frankfurt_000001_\\*_camera.json' in" "a missing camera file")
file(WRITE ${cs}/camera/val/frankfurt/frankfurt_000001_000019_camera.json "${camera_json}")
run(0 ${PREPARE} cityscapes --root ${cs} --output ${WORK}/cs --width 32 --height 12 --crop-bottom 8)
expect_err("2 scenes \\(1 train, 1 val\\), 6 frames" "the Cityscapes summary")
expect_text(${WORK}/cs/train.txt "aachen_000000_000000\n")
expect_text(${WORK}/cs/val.txt "frankfurt_000001_000010\n")
expect_png_size(${WORK}/cs/image/aachen_000000_000000/0000002.png 32 12)
# 64 x 24 after the crop (cy unchanged), then halved: f' = f/2, c' = (c + 1/2)/2 - 1/2.
expect_text(${WORK}/cs/image/aachen_000000_000000/cam.txt "50 0 15.5\n0 55 5.75\n0 0 1\n")
run(2 ${PREPARE} cityscapes --root ${cs} --output ${WORK}/cs_bad2 --crop-bottom 32)
expect_err("--crop-bottom 32 must be in \\[0, 32\\)" "a crop larger than the image")
file(WRITE ${cs}/camera/val/frankfurt/frankfurt_000001_000019_camera.json "{\"intrinsic\": {\"fx\": 1,}}")
run(1 ${PREPARE} cityscapes --root ${cs} --output ${WORK}/cs_bad3)
expect_err("frankfurt_000001_000019_camera.json' line 1 column 24: expected a string" "malformed JSON")

# ---------------------------------------------------------------------------------------------
# The synthetic KITTI raw tree prepared at its own size is insta_dm_synth's dataset.
if(SYNTH)
  set(same --width 64 --height 32 --scenes 2 --frames 3 --objects 2 --seed 11)
  run(0 ${SYNTH} --output ${WORK}/builtin ${same} --quiet)
  run(0 ${PREPARE} synthetic-kitti-raw --output ${WORK}/raw2 ${same})
  run(0 ${PREPARE} kitti --raw ${WORK}/raw2 --output ${WORK}/prepared --width 64 --height 32 --cameras 2)
  foreach(i 0 1)
    math(EXPR d "${i} + 1")
    set(a ${WORK}/builtin/image/synth_000${i})
    set(b ${WORK}/prepared/image/2000_01_01_drive_000${d}_sync_02)
    foreach(f 0000000.png 0000001.png 0000002.png cam.txt)
      file(SHA256 ${a}/${f} ha)
      file(SHA256 ${b}/${f} hb)
      if(NOT ha STREQUAL hb)
        message(FATAL_ERROR "${b}/${f} differs from insta_dm_synth's ${a}/${f}")
      endif()
    endforeach()
  endforeach()
  message(STATUS "prepared synthetic KITTI raw = insta_dm_synth: 6 images and 2 cam.txt identical")
endif()
