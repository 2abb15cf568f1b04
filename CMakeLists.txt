cmake_minimum_required(VERSION 3.18)
project(pnbridge VERSION 0.1.0 LANGUAGES C)

# Layers (DESIGN.md §2), each one static library, linked one way:
#
#   pnbcore   src/{base,bvh,axis,proto,splice,synth}   no libuv, no BLAS
#   pnbmodel  model/        the network, on OpenBLAS   -> pnbcore
#   pnbnet    net/          every socket, on libuv     -> pnbcore
#   pnbapp    src/cli/      the commands, on top       -> all three
#   pnbridge  src/cli/main.c, the dispatch             -> pnbapp
#
# Each layer also compiles against an include root of its own (build/layers/)
# that holds only the folders it may see, so an include against the grain
# fails to compile, not just to link.  Sources are picked up by glob so that
# a new module is one new file, not a build edit.

option(PNB_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(PNB_WERROR "Turn compiler warnings into errors (CI does)" OFF)
option(PNB_BENCH "Build the benchmarks in tests/bench" ON)
option(PNB_FUZZ "Build the libFuzzer targets in tests/fuzz instead of the tests (clang only)" OFF)
option(PNB_ASSERT "Keep assert() in optimized builds (CI's sanitizer build does)" OFF)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

# -O2 for Release, never -ffast-math: the code checks for NaN and inf.
set(CMAKE_C_FLAGS_RELEASE "-O2 -DNDEBUG")
set(CMAKE_C_FLAGS_RELWITHDEBINFO "-O2 -g -DNDEBUG")
if(PNB_ASSERT)
  set(CMAKE_C_FLAGS_RELEASE "-O2")
  set(CMAKE_C_FLAGS_RELWITHDEBINFO "-O2 -g")
endif()

set(PNB_WARNINGS
  -Wall -Wextra -Wshadow -Wstrict-prototypes -Wmissing-prototypes
  -Wconversion -Wcast-qual -Wformat=2 -Wundef -Wdouble-promotion
  -Wpointer-arith -Wvla -Wno-sign-conversion)
if(PNB_WERROR)
  list(APPEND PNB_WARNINGS -Werror)
endif()
add_compile_options(${PNB_WARNINGS})
add_compile_definitions(_POSIX_C_SOURCE=200809L _DEFAULT_SOURCE
  PNB_VERSION="${PROJECT_VERSION}")

if(PNB_FUZZ)
  # Coverage for every library object; the fuzz targets add libFuzzer's main.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer
    -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
elseif(PNB_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer
    -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBUV REQUIRED IMPORTED_TARGET libuv)
pkg_check_modules(CJSON REQUIRED IMPORTED_TARGET libcjson)
pkg_check_modules(OPENBLAS REQUIRED IMPORTED_TARGET openblas)
pkg_check_modules(LIBLO REQUIRED IMPORTED_TARGET liblo)
pkg_check_modules(NATS REQUIRED IMPORTED_TARGET libnats)
find_library(MATH_LIB m)
find_package(Threads REQUIRED)

set(PNB_CORE_DIRS base bvh axis proto splice synth)
set(PNB_CORE_SOURCES "")
foreach(d ${PNB_CORE_DIRS})
  file(GLOB s CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/src/${d}/*.c)
  list(APPEND PNB_CORE_SOURCES ${s})
endforeach()
file(GLOB PNB_MODEL_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/model/*.c)
file(GLOB PNB_NET_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/net/*.c)
file(GLOB PNB_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/src/cli/*.c)

# pnb_include_root(NAME DIR...): build/layers/NAME/ with a link to each of
# the source folders DIR (relative to the source tree) and nothing else.
function(pnb_include_root name)
  set(root ${CMAKE_BINARY_DIR}/layers/${name})
  file(REMOVE_RECURSE ${root})
  foreach(d ${ARGN})
    get_filename_component(parent ${root}/${d} DIRECTORY)
    file(MAKE_DIRECTORY ${parent})
    file(CREATE_LINK ${CMAKE_SOURCE_DIR}/${d} ${root}/${d} SYMBOLIC)
  endforeach()
  set(PNB_ROOT_${name} ${root} PARENT_SCOPE)
endfunction()
set(PNB_CORE_ROOT_DIRS "")
foreach(d ${PNB_CORE_DIRS})
  list(APPEND PNB_CORE_ROOT_DIRS src/${d})
endforeach()
pnb_include_root(core ${PNB_CORE_ROOT_DIRS})
pnb_include_root(model ${PNB_CORE_ROOT_DIRS} model)
pnb_include_root(net ${PNB_CORE_ROOT_DIRS} net)
pnb_include_root(app ${PNB_CORE_ROOT_DIRS} src/cli model net tests)

# A target's own include root is PRIVATE: what a layer may see is its own
# business, and a layer above gets the wider root of its own.
add_library(pnbcore STATIC ${PNB_CORE_SOURCES})
target_include_directories(pnbcore PRIVATE ${PNB_ROOT_core})
target_link_libraries(pnbcore PUBLIC PkgConfig::CJSON ${MATH_LIB} Threads::Threads)

add_library(pnbmodel STATIC ${PNB_MODEL_SOURCES})
target_include_directories(pnbmodel PRIVATE ${PNB_ROOT_model})
# OpenBLAS's headers are the model's alone (PRIVATE: its include folder is
# not passed on), so <cblas.h> from any other layer fails to compile; the
# library is still linked into whatever links pnbmodel.
target_link_libraries(pnbmodel PUBLIC pnbcore PRIVATE PkgConfig::OPENBLAS)

add_library(pnbnet STATIC ${PNB_NET_SOURCES})
target_include_directories(pnbnet PRIVATE ${PNB_ROOT_net})
target_link_libraries(pnbnet PUBLIC pnbcore PkgConfig::LIBUV Threads::Threads)
# liblo serialises the OSC output (net/osc.c) and is net's alone.  Its
# headers sit on the system include path, so tests/test_layers.sh, not the
# include roots, keeps them out of the other layers.
target_link_libraries(pnbnet PRIVATE PkgConfig::LIBLO)
# The NATS client is net/nats.c's alone (PRIVATE, as OpenBLAS is the model's).
target_link_libraries(pnbnet PRIVATE PkgConfig::NATS)

# The viewer's page (net/www/*) is compiled into pnbnet, so the binary serves
# it with no files at run time; regenerated whenever a file there changes.
file(GLOB PNB_WWW_FILES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/net/www/*)
set(PNB_WWW_C ${CMAKE_BINARY_DIR}/generated/www_assets.c)
add_custom_command(OUTPUT ${PNB_WWW_C}
  COMMAND ${CMAKE_COMMAND} -DWWW_DIR=${CMAKE_SOURCE_DIR}/net/www -DOUT=${PNB_WWW_C}
          -P ${CMAKE_SOURCE_DIR}/cmake/embed_www.cmake
  DEPENDS ${PNB_WWW_FILES} ${CMAKE_SOURCE_DIR}/cmake/embed_www.cmake
  COMMENT "Embedding the viewer's files (net/www)" VERBATIM)
target_sources(pnbnet PRIVATE ${PNB_WWW_C})

list(REMOVE_ITEM PNB_CLI_SOURCES ${CMAKE_SOURCE_DIR}/src/cli/main.c)
add_library(pnbapp STATIC ${PNB_CLI_SOURCES})
target_include_directories(pnbapp PUBLIC ${PNB_ROOT_app})
target_link_libraries(pnbapp PUBLIC pnbnet pnbmodel pnbcore)

add_executable(pnbridge src/cli/main.c)
target_link_libraries(pnbridge PRIVATE pnbapp)
set_target_properties(pnbridge PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})

if(PNB_FUZZ)
  add_subdirectory(tests/fuzz)
  return()
endif()
enable_testing()
add_subdirectory(tests)
