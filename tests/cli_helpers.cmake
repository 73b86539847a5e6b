# tests/cli_helpers.cmake: the helpers of the command-line tests (cmake -P scripts under tests/),
# included by each as include(${CMAKE_CURRENT_LIST_DIR}/../cli_helpers.cmake).

# Runs ARGN, fails unless it exits with expect_rc; its stdout and stderr go to last_out, last_err.
function(run expect_rc)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT rc EQUAL expect_rc)
    message(FATAL_ERROR "expected exit status ${expect_rc}, got ${rc} from:\n  ${ARGN}\nstdout:\n${out}\nstderr:\n${err}")
  endif()
  set(last_out "${out}" PARENT_SCOPE)
  set(last_err "${err}" PARENT_SCOPE)
endfunction()

# The last command's stdout must match `pattern`; `what` names what it shows in the failure.
function(expect_out pattern what)
  if(NOT last_out MATCHES "${pattern}")
    message(FATAL_ERROR "stdout lacks ${what} ('${pattern}'):\n${last_out}")
  endif()
endfunction()

# The last command's stderr must match `pattern`; `what` names the bad input in the failure.
function(expect_err pattern what)
  if(NOT last_err MATCHES "${pattern}")
    message(FATAL_ERROR "no clear message for ${what} ('${pattern}'):\n${last_err}")
  endif()
endfunction()

function(expect_file path)
  if(NOT EXISTS ${path})
    message(FATAL_ERROR "missing ${path}")
  endif()
endfunction()

function(expect_no_file path)
  if(EXISTS ${path})
    message(FATAL_ERROR "${path} should not exist")
  endif()
endfunction()

function(expect_in_file path pattern what)
  file(READ ${path} text)
  if(NOT text MATCHES "${pattern}")
    message(FATAL_ERROR "${path} lacks ${what} ('${pattern}'):\n${text}")
  endif()
endfunction()
