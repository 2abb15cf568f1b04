cmake_minimum_required(VERSION 3.18)
project(pnbridge VERSION 0.1.0 LANGUAGES C)

# Layout (DESIGN §8): src/ is the core and never includes libuv, model/ is
# the network on OpenBLAS, net/ is every piece of I/O on libuv.  Sources are
# picked up by glob so that a new module is one new file, not a build edit.

option(PNB_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(PNB_WERROR "Turn compiler warnings into errors (CI does)" OFF)
option(PNB_BENCH "Build the benchmarks in tests/bench" ON)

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

if(PNB_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer
    -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBUV REQUIRED IMPORTED_TARGET libuv)
pkg_check_modules(CJSON REQUIRED IMPORTED_TARGET libcjson)
pkg_check_modules(OPENBLAS REQUIRED IMPORTED_TARGET openblas)
find_library(MATH_LIB m)
find_package(Threads REQUIRED)

file(GLOB PNB_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/src/*.c)
list(REMOVE_ITEM PNB_CORE_SOURCES ${CMAKE_SOURCE_DIR}/src/main.c)
file(GLOB PNB_MODEL_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/model/*.c)
file(GLOB PNB_NET_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/net/*.c)

add_library(pnbcore STATIC ${PNB_CORE_SOURCES})
target_include_directories(pnbcore PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(pnbcore PUBLIC PkgConfig::CJSON ${MATH_LIB})

# A layer with no sources yet is an interface library, so the build works
# at every step of the project's growth.
function(pnb_layer name sources)
  if(sources)
    add_library(${name} STATIC ${sources})
    set(${name}_scope PUBLIC PARENT_SCOPE)
  else()
    add_library(${name} INTERFACE)
    set(${name}_scope INTERFACE PARENT_SCOPE)
  endif()
endfunction()

pnb_layer(pnbmodel "${PNB_MODEL_SOURCES}")
target_link_libraries(pnbmodel ${pnbmodel_scope} pnbcore PkgConfig::OPENBLAS)

pnb_layer(pnbnet "${PNB_NET_SOURCES}")
target_link_libraries(pnbnet ${pnbnet_scope} pnbmodel pnbcore PkgConfig::LIBUV Threads::Threads)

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

add_executable(pnbridge src/main.c)
target_link_libraries(pnbridge PRIVATE pnbnet pnbmodel pnbcore)
set_target_properties(pnbridge PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})

enable_testing()
add_subdirectory(tests)
