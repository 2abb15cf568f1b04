# The libFuzzer targets, built from the project's own libraries (so the
# sources they test are the build's, with no second list to keep), one
# executable per `int fuzz_NAME(...)` declared in targets.h.  Configured
# only with -DPNB_FUZZ=ON and clang (tests/fuzz/run.sh does both).

file(STRINGS ${CMAKE_CURRENT_SOURCE_DIR}/targets.h PNB_FUZZ_DECLS REGEX "^int fuzz_[a-z0-9_]+\\(")
set(PNB_FUZZ_TARGETS "")
foreach(line ${PNB_FUZZ_DECLS})
  string(REGEX REPLACE "^int fuzz_([a-z0-9_]+)\\(.*" "\\1" t "${line}")
  list(APPEND PNB_FUZZ_TARGETS ${t})
  add_executable(fuzz_${t} fuzz_main.c targets.c)
  target_compile_definitions(fuzz_${t} PRIVATE FUZZ_TARGET=fuzz_${t})
  target_include_directories(fuzz_${t} PRIVATE ${PNB_ROOT_app})
  target_link_libraries(fuzz_${t} PRIVATE pnbmodel pnbcore)
  target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer)
  set_target_properties(fuzz_${t} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
endforeach()

add_executable(fuzz_make_seeds make_seeds.c)
target_include_directories(fuzz_make_seeds PRIVATE ${PNB_ROOT_app})
target_link_libraries(fuzz_make_seeds PRIVATE pnbmodel pnbcore)
set_target_properties(fuzz_make_seeds PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})

# Written for run.sh, which runs each target in turn.
file(WRITE ${CMAKE_BINARY_DIR}/fuzz_targets.txt "${PNB_FUZZ_TARGETS}")
