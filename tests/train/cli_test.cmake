# The insta_dm_train command line end to end, at a tiny size: train, eval, infer, generate, and
# the exit status 2 with a clear message for bad input.
#   cmake -DTRAIN=path/to/insta_dm_train -DWORK=scratch/folder -P cli_test.cmake
if(NOT TRAIN OR NOT WORK)
  message(FATAL_ERROR "usage: cmake -DTRAIN=... -DWORK=... -P cli_test.cmake")
endif()
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})
set(data_opts --synthetic-scenes 2 --synthetic-frames 6 --synthetic-objects 3 --cache ${WORK}/cache --threads 2)
set(common --size 64x32 ${data_opts})

include(${CMAKE_CURRENT_LIST_DIR}/../cli_helpers.cmake)

run(0 ${TRAIN} generate ${common})
string(STRIP "${last_out}" dataset)
expect_file(${dataset}/train.txt)

run(0 ${TRAIN} train ${common} --steps 3 --batch-size 2 --vis-every 2 --eval-every 2 --out ${WORK}/run)
foreach(f checkpoint.pt log.csv eval.json eval.txt eval_log.csv pictures/step_000002.png pictures/last.png)
  expect_file(${WORK}/run/${f})
endforeach()
if(NOT last_out MATCHES "AbsRel")
  message(FATAL_ERROR "train printed no evaluation table:\n${last_out}")
endif()
file(STRINGS ${WORK}/run/log.csv rows)
list(LENGTH rows n)
if(NOT n EQUAL 4)
  message(FATAL_ERROR "log.csv: expected a header and 3 rows, got ${n} lines")
endif()
file(STRINGS ${WORK}/run/eval_log.csv rows)
list(LENGTH rows n)
if(NOT n EQUAL 2)
  message(FATAL_ERROR "eval_log.csv (--eval-every 2, 3 steps): expected a header and 1 row, got ${n} lines")
endif()
# The synthetic data says how its objects move: the table splits the object pixels.
if(NOT last_out MATCHES "w/ camera" AND NOT last_out MATCHES " parked" AND NOT last_out MATCHES " moving")
  message(FATAL_ERROR "train printed no object rows by motion:\n${last_out}")
endif()

run(0 ${TRAIN} train ${common} --steps 4 --batch-size 2 --out ${WORK}/run --resume --no-eval)
file(STRINGS ${WORK}/run/log.csv rows)
list(LENGTH rows n)
if(NOT n EQUAL 5)
  message(FATAL_ERROR "log.csv after --resume: expected a header and 4 rows, got ${n} lines")
endif()

run(0 ${TRAIN} eval ${data_opts} --checkpoint ${WORK}/run/checkpoint.pt --json ${WORK}/eval.json)
expect_file(${WORK}/eval.json)
# The held-out synthetic scenes have camera poses: the Ego-PoseNet's odometry next to the depth.
if(NOT last_out MATCHES "snippet ATE 3 frames [0-9.]+ \\+- [0-9.]+ m \\([0-9]+\\), 5 frames [0-9.]+ \\+- [0-9.]+ m \\([0-9]+\\); Sim\\(3\\) ATE")
  message(FATAL_ERROR "eval printed no odometry line:\n${last_out}")
endif()
file(READ ${WORK}/eval.json eval_text)
if(NOT eval_text MATCHES "\"odometry\": {\"evaluated\": true, \"sequences\": [1-9]")
  message(FATAL_ERROR "eval.json has no odometry:\n${eval_text}")
endif()
run(0 ${TRAIN} infer --checkpoint ${WORK}/run/checkpoint.pt ${dataset}/image/synth_0001/0000000.png --out ${WORK}/infer)
expect_file(${WORK}/infer/0000000_depth.png)
expect_file(${WORK}/infer/0000000_depth.npy)

# The diagnostic --supervised-depth: DepthNet against the ground truth, evaluated; not with --oracle-depth.
run(0 ${TRAIN} train ${common} --steps 2 --batch-size 2 --supervised-depth --out ${WORK}/sup)
expect_file(${WORK}/sup/eval.json)
run(2 ${TRAIN} train ${common} --steps 2 --supervised-depth --oracle-depth --out ${WORK}/sup2)
expect_err("--supervised-depth and --oracle-depth" "--supervised-depth with --oracle-depth")

# A run whose ego-motion has left the image (every pixel out of view, the losses 0) says so.
run(0 ${TRAIN} train ${common} --steps 45 --batch-size 1 --pose-lr-scale 1000 --no-eval --no-pictures -q
    --out ${WORK}/collapse)
expect_err("warning: .* stayed in view .*--pose-lr-scale" "a run whose pixels all left the view")
if(last_err MATCHES "stayed in view" AND NOT last_err MATCHES "for 20 steps in a row")
  message(FATAL_ERROR "the out-of-view warning names no step count:\n${last_err}")
endif()

# The presets' loss weights, printed when training starts: recommended (the default), paper.
run(0 ${TRAIN} train ${common} --steps 1 --batch-size 2 --no-eval --no-pictures --out ${WORK}/preset)
expect_err("weights r,g,s,t,h 1,0.5,0.05,0.1,0.01," "the recommended preset's weights by default")
run(0 ${TRAIN} train ${common} --steps 1 --batch-size 2 --no-eval --no-pictures --preset paper --out ${WORK}/preset)
expect_err("weights r,g,s,t,h 1,0.5,0.05,0.1,0.001," "the paper preset's weights")
run(2 ${TRAIN} train ${common} --preset nonsense --out ${WORK}/bad)
expect_err("preset" "a bad --preset")

# Single conventions: the reference's L_r support trains; a value that is not one is refused.
run(0 ${TRAIN} train ${common} --steps 1 --batch-size 2 --reconstruction-support pixel --pose-lr-scale 3
    --background-validity mask --geometric-support background --pose-order both --no-eval --no-pictures
    --out ${WORK}/pixel)
expect_file(${WORK}/pixel/log.csv)
run(2 ${TRAIN} train ${common} --reconstruction-support nonsense --out ${WORK}/bad)
expect_err("reconstruction-support" "a bad --reconstruction-support")
run(2 ${TRAIN} train ${common} --geometric-support objects --out ${WORK}/bad)
expect_err("geometric-support" "a bad --geometric-support")
run(2 ${TRAIN} train ${common} --pose-order sideways --out ${WORK}/bad)
expect_err("pose-order" "a bad --pose-order")
run(2 ${TRAIN} train ${common} --eval-every -1 --out ${WORK}/bad)
expect_err("--eval-every must be >= 0, got -1" "a bad --eval-every")

# The Table 3 ablation, two of the six configurations: a table with the constant-depth floor, JSON.
run(0 ${TRAIN} ablation ${common} --steps 2 --batch-size 2 --variants baseline,full --no-pictures --out ${WORK}/abl)
foreach(f ablation.json ablation.txt baseline/eval.json full/eval.json full/log.csv)
  expect_file(${WORK}/abl/${f})
endforeach()
if(NOT last_out MATCHES "ATE 3f / Sim\\(3\\)" OR NOT last_out MATCHES "full +yes +yes +forward +[|][^|]+[|][^|]+[|] +[0-9.]+ +[0-9.]+ +[|]")
  message(FATAL_ERROR "ablation printed no ATE column:\n${last_out}")
endif()
if(NOT last_out MATCHES "baseline .*full .*\\(constant\\)")
  message(FATAL_ERROR "ablation printed no table with both rows and the constant-depth floor:\n${last_out}")
endif()
file(READ ${WORK}/abl/ablation.json abl_json)
if(NOT abl_json MATCHES "\"variant\": \"full\"" OR NOT abl_json MATCHES "\"variant\": \"constant depth\"")
  message(FATAL_ERROR "ablation.json lacks a row:\n${abl_json}")
endif()

# Bad input: exit status 2 and a message naming the problem.
run(2 ${TRAIN} train ${data_opts} --size 10x10 --out ${WORK}/bad)
expect_err("size" "a bad --size")
run(2 ${TRAIN} train --data ${WORK}/does-not-exist --out ${WORK}/bad)
expect_err("does-not-exist" "a missing --data folder")
run(2 ${TRAIN} train ${common} --variant nonsense --out ${WORK}/bad)
run(2 ${TRAIN} infer --checkpoint ${WORK}/missing.pt ${dataset}/image/synth_0001/0000000.png)
message(STATUS "insta_dm_train command line: all checks passed")
