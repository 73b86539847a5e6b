# insta_dm_eval_depth and insta_dm_eval_odometry end to end on the small files of eval_data/
# (written by hand; the expected figures are worked out next to each check), and the exit status 2
# with a clear message for bad input.
#   cmake -DDEPTH=... -DODOMETRY=... -DWORK=scratch/folder -P eval_cli_test.cmake
if(NOT DEPTH OR NOT ODOMETRY OR NOT WORK)
  message(FATAL_ERROR "usage: cmake -DDEPTH=... -DODOMETRY=... -DWORK=... -P eval_cli_test.cmake")
endif()
set(D ${CMAKE_CURRENT_LIST_DIR}/eval_data)
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})

include(${CMAKE_CURRENT_LIST_DIR}/../cli_helpers.cmake)

# ---- depth. gt/a: 1..24 m, pred/a = gt / 2 (median scale 2: no error); gt/b: 10 m, pred/b the
# same but 20 m at (2, 3): AbsRel 1 / 24. Without a crop the mean over the images is 1 / 48.
run(0 ${DEPTH} --pred ${D}/pred --gt ${D}/gt --crop none --mask object=${D}/object --json ${WORK}/depth.json)
expect_out("2 images; scaling median, crop none, per_image" "the options")
expect_out("all +0\\.0208 " "AbsRel 1/48")
# object: only b has a mask, its pixels (2, 3) (error 1) and (0, 0) (none): 0.5 over 1 image.
expect_out("object +0\\.5000 [^\n]* 1\n" "the object subset")
expect_in_file(${WORK}/depth.json "\"abs_rel\": 0\\.0208333" "AbsRel 1/48")
expect_in_file(${WORK}/depth.json "\"crop\": \"none\"" "the crop")
# The Garg crop of 4 x 6 keeps rows 1-2, columns 0-4: b's bad pixel is 1 of 10: (0 + 1/10) / 2.
run(0 ${DEPTH} --pred ${D}/pred --gt ${D}/gt)
expect_out("crop garg" "the default crop")
expect_out("all +0\\.0500 " "AbsRel 1/20 with the Garg crop")
# Disparities: the same predictions as 1 / depth.
run(0 ${DEPTH} --pred ${D}/disp --gt ${D}/gt --disparity --crop none)
expect_out("all +0\\.0208 " "AbsRel 1/48 from disparities")
# No scaling: a at half its depth (AbsRel 0.5), b 1/24.
run(0 ${DEPTH} --pred ${D}/pred --gt ${D}/gt --crop none --scaling none)
expect_out("all +0\\.2708 " "AbsRel (0.5 + 1/24) / 2 without scaling")

# A prediction at another size is resized bilinearly (centre-aligned, clamped) to the ground truth's:
# pred 2 x 2 with columns 10, 25 -> columns 10, 10, 15, 20, 25, 25 against 10, 20, ..., 60 m; median
# scale 35 / 17.5 = 2 -> 20, 20, 30, 40, 50, 50: AbsRel (1 + 0 + 0 + 0 + 0 + 1/6) / 6 = 0.1944.
run(0 ${DEPTH} --pred ${D}/resize/pred --gt ${D}/resize/gt --crop none)
expect_out("all +0\\.1944 " "the resized prediction's AbsRel")

# Bad input: exit status 2 and a message naming what is wrong.
run(2 ${DEPTH} --pred ${D}/gt_poses.txt --gt ${D}/gt)
expect_err("--pred .*is not a folder" "a prediction path that is not a folder")
run(2 ${DEPTH} --pred ${D}/object --gt ${D}/gt)
expect_err("no prediction .*a\\.npy" "a missing prediction")
run(2 ${DEPTH} --pred ${D}/pred --gt ${D}/gt --mask object)
expect_err("NAME=FOLDER" "a malformed --mask")
run(2 ${DEPTH} --pred ${D}/pred --gt ${D}/gt --mask none=${D}/empty_mask)
expect_err("--mask none: empty" "a subset without pixels (empty_mask/a.npy is all zeros)")
run(2 ${DEPTH} --pred ${D}/pred --gt ${D}/gt --crop middle)
expect_err("--crop" "a bad crop name")
run(2 ${DEPTH} --pred ${D}/pred --gt ${D}/gt --scaling given --scale -1)
expect_err("'scale'" "a negative scale")

# ---- odometry. gt: identity rotations, centres (x, 0, z) on a bent line; pred: every centre
# halved; pred_relative: the same prediction as P_{i->i+1}.
run(0 ${ODOMETRY} --gt ${D}/gt_poses.txt --pred ${D}/pred_poses.txt --json ${WORK}/odo.json --plot ${WORK}/odo.png)
expect_out("12 poses" "the pose count")
expect_out("ATE \\(m, sim3, scale 2\\) +0\\.0000 " "ATE 0 after Sim(3) alignment, scale 2")
expect_out("snippet ATE \\(3 frames[^\n]*: 0\\.0000 \\+- 0\\.0000 over 10 snippets" "3-frame snippet ATE")
expect_out("snippet ATE \\(5 frames[^\n]*over 8 snippets" "5-frame snippet ATE")
expect_in_file(${WORK}/odo.json "\"alignment\": \"sim3\", \"scale\": 2[,.]" "the alignment")
expect_in_file(${WORK}/odo.json "\"length\": 5, \"stride\": 1, \"scale\": \"least_squares\", \"norm\": \"sfmlearner\"" "the snippet options")
file(READ ${WORK}/odo.png png_head LIMIT 8 HEX)
if(NOT png_head STREQUAL "89504e470d0a1a0a")
  message(FATAL_ERROR "odo.png is not a PNG (${png_head})")
endif()
run(0 ${ODOMETRY} --gt ${D}/gt_poses.txt --pred-relative ${D}/pred_relative.txt)
expect_out("ATE \\(m, sim3, scale 2\\) +0\\.0000 " "the same result from relative pose vectors")
# Without alignment every error is |t_i| / 2: rmse 3.6199 (sqrt of the mean of x^2 + z^2, halved).
run(0 ${ODOMETRY} --gt ${D}/gt_poses.txt --pred ${D}/pred_poses.txt --alignment none)
expect_out("ATE \\(m, none, scale 1\\) +3\\.6199 " "the unaligned ATE")

# A straight prediction cannot be aligned in Sim(3) (the rotation about its line is undetermined):
# said so, and the snippet ATE is still computed.
string(REPEAT "0 0 -0.5 0 0 0\n" 11 straight)
file(WRITE ${WORK}/straight.txt "${straight}")
run(0 ${ODOMETRY} --gt ${D}/gt_poses.txt --pred-relative ${WORK}/straight.txt --json ${WORK}/straight.json)
expect_out("ATE \\(m, sim3\\): not computed: umeyama: the points are collinear" "the degenerate alignment")
expect_out("snippet ATE \\(3 frames[^\n]*over 10 snippets" "the snippet ATE of a straight prediction")
expect_in_file(${WORK}/straight.json "\"ate\": {\"error\": \"umeyama: " "the JSON's error")

file(WRITE ${WORK}/short.txt "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n1 0 0 0 0 1 0 0 0 0 1 2\n")
run(2 ${ODOMETRY} --gt ${D}/gt_poses.txt --pred ${WORK}/short.txt)
expect_err("3 poses.*12" "prediction and ground truth of different lengths")
file(WRITE ${WORK}/cols.txt "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
run(2 ${ODOMETRY} --gt ${WORK}/cols.txt --pred ${D}/pred_poses.txt)
expect_err("cols\\.txt.*line 2.*11 numbers" "a pose line with 11 numbers")
file(WRITE ${WORK}/nan.txt "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 nan 0 1 0 0 0 0 1 1\n")
run(2 ${ODOMETRY} --gt ${D}/gt_poses.txt --pred ${WORK}/nan.txt)
expect_err("nan\\.txt.*line 2.*non-finite" "a non-finite pose")
file(WRITE ${WORK}/rel.txt "0 0 1 0 0\n")
run(2 ${ODOMETRY} --gt ${D}/gt_poses.txt --pred-relative ${WORK}/rel.txt)
expect_err("rel\\.txt.*line 1.*expected 6" "a pose vector with 5 numbers")
run(2 ${ODOMETRY} --gt ${D}/gt_poses.txt)
expect_err("--pred" "no prediction")
run(2 ${ODOMETRY} --gt ${D}/gt_poses.txt --pred ${D}/pred_poses.txt --pred-relative ${D}/pred_relative.txt)
run(2 ${ODOMETRY} --gt ${D}/gt_poses.txt --pred ${D}/pred_poses.txt --snippets 3,x)
expect_err("--snippets" "a bad snippet list")
run(2 ${ODOMETRY} --gt ${WORK}/missing.txt --pred ${D}/pred_poses.txt)
expect_err("missing\\.txt" "a missing file")
