/* The libFuzzer entry for one target, chosen at compile time with
 * -DFUZZ_TARGET=fuzz_<name> (tests/fuzz/run.sh builds one per target). */
#include "tests/fuzz/targets.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    return FUZZ_TARGET(data, size);
}
