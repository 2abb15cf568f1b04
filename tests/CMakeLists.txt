# Every tests/test_*.c is one test executable, and every tests/test_*.sh one
# shell test; both are registered with CTest under their file's stem.  They
# find the shared data and the pnbridge binary through the environment.
# What the C tests share (tests/support) is compiled once, into pnbtest;
# what the shell tests share is tests/lib.sh and tests/driver.py.

set(PNB_SHARED_DATA "${CMAKE_SOURCE_DIR}/../shared/data" CACHE PATH
  "Folder with the shared motion capture (tests skip where it is absent)")
set(PNB_TEST_ENV
  "PNB_SHARED_DATA=${PNB_SHARED_DATA}"
  "PNB_SOURCE_DIR=${CMAKE_SOURCE_DIR}"
  "PNB_BINARY=$<TARGET_FILE:pnbridge>"
  "PNB_TEST_TMP=${CMAKE_BINARY_DIR}/test-tmp")

file(GLOB PNB_TEST_SUPPORT CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/support/*.c)
add_library(pnbtest STATIC ${PNB_TEST_SUPPORT})
target_link_libraries(pnbtest PUBLIC pnbapp)

file(GLOB PNB_C_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.c)
foreach(src ${PNB_C_TESTS})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE pnbtest)
  add_dependencies(${name} pnbridge)
  add_test(NAME ${name} COMMAND ${name})
  set_tests_properties(${name} PROPERTIES ENVIRONMENT "${PNB_TEST_ENV}"
    SKIP_RETURN_CODE 77 TIMEOUT 300)
endforeach()

file(GLOB PNB_SH_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.sh)
foreach(src ${PNB_SH_TESTS})
  get_filename_component(name ${src} NAME_WE)
  add_test(NAME ${name} COMMAND bash ${src})
  set_tests_properties(${name} PROPERTIES ENVIRONMENT "${PNB_TEST_ENV}"
    SKIP_RETURN_CODE 77 TIMEOUT 300)
endforeach()

# Tests whose checks are on timing (frame spacing, latency, a detector's
# moment) and that run long: .ci/run leaves them out of the sanitizer build,
# where the instrumented bridge is several times slower, and runs them in the
# plain build only.  Each is still run by `./setup test`.
set(PNB_TIMING_TESTS test_splice_live test_detect_live test_detect_shared test_peers
  test_splice_pause test_splice_hold test_splice_jitter test_play_timing test_viewer)
foreach(name ${PNB_TIMING_TESTS})
  if(TEST ${name})
    set_tests_properties(${name} PROPERTIES LABELS timing)
  endif()
endforeach()

if(PNB_BENCH)
  file(GLOB PNB_BENCHES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench/bench_*.c)
  foreach(src ${PNB_BENCHES})
    get_filename_component(name ${src} NAME_WE)
    add_executable(${name} ${src})
    target_link_libraries(${name} PRIVATE pnbtest)
    if(name STREQUAL "bench_model")  # times OpenBLAS itself, through <cblas.h>
      target_link_libraries(${name} PRIVATE PkgConfig::OPENBLAS)
    endif()
    set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bench)
  endforeach()
endif()
