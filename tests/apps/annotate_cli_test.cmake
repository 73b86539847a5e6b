# The auto-annotation tools end to end on a tiny synthetic dataset: insta_dm_annotate_benchmark
# writes a KITTI-VIS dataset, the simulated segmenter's masks (no identities) and the true tracks;
# insta_dm_annotate tracks the masks with the exact flows; insta_dm_eval_mots scores the result
# against the true tracks (sMOTSA 100, IDS 0 on exact masks); bad input exits 2 with a message
# naming the file.
#   cmake -DANNOTATE=... -DEVAL=... -DBENCH=... -DWORK=scratch -P annotate_cli_test.cmake
if(NOT ANNOTATE OR NOT EVAL OR NOT BENCH OR NOT WORK)
  message(FATAL_ERROR "usage: cmake -DANNOTATE=... -DEVAL=... -DBENCH=... -DWORK=... -P annotate_cli_test.cmake")
endif()
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})

include(${CMAKE_CURRENT_LIST_DIR}/../cli_helpers.cmake)

function(expect what text pattern)
  if(NOT text MATCHES "${pattern}")
    message(FATAL_ERROR "${what}: expected to match '${pattern}', got:\n${text}")
  endif()
endfunction()

set(data ${WORK}/synth)
run(0 ${BENCH} --write ${data} --scenes 2 --frames 5 --objects 6 --size 160x64 --gt-min-pixels 50 --levels 0)
foreach(f train.txt segmenter/synth_0000/0000000.npy mots_gt/synth_0000.txt flow_f/synth_0000/0000000.flo)
  if(NOT EXISTS ${data}/${f})
    message(FATAL_ERROR "benchmark --write: missing ${f}")
  endif()
endforeach()

# Annotate scene 0 into a fresh KITTI-VIS root.
set(out ${WORK}/vis)
run(0 ${ANNOTATE} --masks ${data}/segmenter/synth_0000 --npy-no-channel0 --flow-f ${data}/flow_f/synth_0000
    --flow-b ${data}/flow_b/synth_0000 --images ${data}/image/synth_0000 --intrinsics ${data}/image/synth_0000/cam.txt
    --output ${out} --scene synth_0000 --min-pixels 50 --quiet)
expect("annotate summary" "${last_out}" "tracks: [0-9]+")
expect("annotate summary" "${last_out}" "5 frames of 160 x 64")
foreach(f train.txt image/synth_0000/cam.txt image/synth_0000/0000004.png segmentation/synth_0000/0000004.npy
        flow_b/synth_0000/0000003.flo mots/synth_0000.txt preview/synth_0000.png)
  if(NOT EXISTS ${out}/${f})
    message(FATAL_ERROR "annotate: missing ${f}")
  endif()
endforeach()
file(STRINGS ${out}/train.txt split)
if(NOT split STREQUAL "synth_0000")
  message(FATAL_ERROR "annotate: train.txt holds '${split}'")
endif()

# The annotation against the true tracks: exact masks and exact flow recover them.
run(0 ${EVAL} --gt ${data}/mots_gt/synth_0000.txt --pred ${out}/mots/synth_0000.txt --json ${WORK}/m.json)
expect("eval table" "${last_out}" "sMOTSA")
file(READ ${WORK}/m.json json)
string(JSON smotsa GET "${json}" all sMOTSA)
string(JSON ids GET "${json}" all IDS)
string(JSON gt GET "${json}" all GT)
if(NOT smotsa MATCHES "^100(\\.0*)?$" OR NOT ids EQUAL 0 OR gt LESS 3)
  message(FATAL_ERROR "exact masks + exact flow: expected sMOTSA 100 and IDS 0 over >= 3 masks, got ${json}")
endif()
# KITTI MOTS instance PNGs: written by --png-dir, read back as --masks (re-tracked) and by the
# evaluation as a folder of sequence folders.
run(0 ${ANNOTATE} --masks ${data}/segmenter/synth_0000 --npy-no-channel0 --flow-f ${data}/flow_f/synth_0000
    --flow-b ${data}/flow_b/synth_0000 --output ${WORK}/vis_png --scene synth_0000 --min-pixels 50
    --png-dir ${WORK}/png/synth_0000 --quiet)
if(NOT EXISTS ${WORK}/png/synth_0000/000004.png)
  message(FATAL_ERROR "annotate --png-dir: no 000004.png")
endif()
file(COPY ${data}/mots_gt/synth_0000.txt DESTINATION ${WORK}/gt_one)
run(0 ${EVAL} --gt ${WORK}/gt_one --pred ${WORK}/png --json ${WORK}/png.json)
file(READ ${WORK}/png.json json)
string(JSON smotsa GET "${json}" classes 1 sMOTSA)
if(NOT smotsa MATCHES "^100(\\.0*)?$")
  message(FATAL_ERROR "PNG prediction of scene 0: expected sMOTSA 100 for cars, got ${json}")
endif()
run(0 ${ANNOTATE} --masks ${WORK}/png/synth_0000 --flow-f ${data}/flow_f/synth_0000 --flow-b ${data}/flow_b/synth_0000
    --output ${WORK}/vis_from_png --scene synth_0000 --quiet)
run(0 ${EVAL} --gt ${data}/mots_gt/synth_0000.txt --pred ${WORK}/vis_from_png/mots/synth_0000.txt --json ${WORK}/m2.json)
file(READ ${WORK}/m2.json json)
string(JSON smotsa GET "${json}" all sMOTSA)
if(NOT smotsa MATCHES "^100(\\.0*)?$")
  message(FATAL_ERROR "re-tracked PNG masks: expected sMOTSA 100, got ${json}")
endif()

# Folders of sequences: a missing prediction counts as empty (all FN).
file(MAKE_DIRECTORY ${WORK}/pred_dir)
run(0 ${EVAL} --gt ${data}/mots_gt --pred ${WORK}/pred_dir --json ${WORK}/empty.json)
file(READ ${WORK}/empty.json json)
string(JSON tp GET "${json}" all TP)
string(JSON fn GET "${json}" all FN)
if(NOT tp EQUAL 0 OR fn LESS 3)
  message(FATAL_ERROR "empty prediction: expected TP 0 and FNs, got ${json}")
endif()

# Bad input: exit 2, the message names the file and what is wrong.
file(WRITE ${WORK}/bad.txt "0 1001 1 64 160 4\n")
run(2 ${EVAL} --gt ${WORK}/bad.txt --pred ${out}/mots/synth_0000.txt)
expect("bad RLE" "${last_err}" "bad.txt.*line 1.*height \\* width")
file(MAKE_DIRECTORY ${WORK}/badflow)
file(WRITE ${WORK}/badflow/0000000.flo "PIEH")
run(2 ${ANNOTATE} --masks ${data}/segmenter/synth_0000 --npy-no-channel0 --flow-f ${WORK}/badflow --flow-b ${WORK}/badflow
    --output ${WORK}/vis2 --quiet)
expect("flow count" "${last_err}" "expected 4 .flo files")
file(MAKE_DIRECTORY ${WORK}/badnpy)
file(WRITE ${WORK}/badnpy/0000000.npy "\x93NUMPY")
run(2 ${ANNOTATE} --masks ${WORK}/badnpy --flow-f ${WORK}/badflow --flow-b ${WORK}/badflow --output ${WORK}/vis3 --quiet)
expect("bad npy" "${last_err}" "0000000.npy")
run(2 ${ANNOTATE} --masks ${data}/segmenter/synth_0000 --output ${WORK}/vis4 --quiet)
expect("no flow" "${last_err}" "flow")
