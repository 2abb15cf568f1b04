/* The model's side of the live splice's connector interface
 * (src/splice/connector_api.h): one const table over nn_runtime
 * (model/infer.h), which the application hands to the bridge. */
#ifndef PNB_MODEL_RUNTIME_API_H
#define PNB_MODEL_RUNTIME_API_H

#include "src/splice/connector_api.h"

/* load is nn_runtime_load, release nn_runtime_free, set_threads
 * nn_set_threads, and so on: a pnb_connector from this table is an
 * nn_runtime. */
extern const pnb_connector_api nn_connector_api;

#endif
