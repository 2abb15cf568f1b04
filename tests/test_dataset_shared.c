/* The training pipeline on the real Bandai-Namco clips, read in place from
 * the shared data (skipped when it is absent): all 174 files load through
 * BVH -> FK -> joint map -> 30 fps -> features, the split follows the
 * sorted-index mod 5 rule (140 train, 34 validation), augmentation gives
 * six sequences per training file, and the statistics are usable. */
#include "model/dataset.h"
#include "model/train.h"
#include "tests/support/check.h"

int main(void)
{
    const char *shared = check_shared_data();
    if (!shared) return CHECK_SKIP;
    const char *src = getenv("PNB_SOURCE_DIR");
    char dir[4096], map_path[4096];
    snprintf(dir, sizeof dir, "%s/bandai-namco-1/data", shared);
    snprintf(map_path, sizeof map_path, "%s/model/maps/bandai-namco.json", src && *src ? src : ".");
    pnb_err err = {0};
    char **files;
    int n;
    const char *paths[1] = {dir};
    if (nn_data_list(paths, 1, &files, &n, &err) != 0) {
        printf("SKIP: %s\n", err.msg);
        return CHECK_SKIP;
    }
    CHECK_INT(n, 174);
    pnb_jointmap map;
    CHECK_INT(pnb_jointmap_load(map_path, &map, &err), 0);
    nn_dataset ds;
    nn_data_opts o = nn_data_defaults();
    int rc = nn_dataset_load(&ds, (const char *const *)files, n, &map, &o, &err);
    CHECK_MSG(rc == 0, "load: %s", err.msg);
    if (rc != 0) {
        nn_data_list_free(files, n);
        return check_summary("test_dataset_shared");
    }
    CHECK_INT(ds.n_files, 174);
    CHECK_INT(ds.n_train_files, 140);
    CHECK_INT(ds.n_val_files, 34);
    CHECK_INT(ds.n_val, 34);
    CHECK_INT(ds.n_train, 140 * 6);
    /* Validation files are exactly those at sorted index 4, 9, 14, ...,
     * and none of them trains. */
    for (int i = 0; i < ds.n_val; i++) {
        CHECK_INT(ds.val[i].file % 5, 4);
        CHECK_INT(ds.val[i].file, 5 * i + 4);
    }
    for (int i = 0; i < ds.n_train; i++) CHECK(ds.train[i].file % 5 != 4);
    for (int i = 1; i < ds.n_files; i++) CHECK(strcmp(ds.files[i - 1], ds.files[i]) < 0);
    /* The clips are 30 fps: speed 1 keeps every frame. */
    long val_frames = 0, train_frames1 = 0, all = 0;
    for (int i = 0; i < ds.n_files; i++) {
        all += ds.file_frames[i];
        if (nn_data_is_val(i)) val_frames += ds.file_frames[i];
    }
    for (int i = 0; i < ds.n_train; i++)
        if (ds.train[i].speed == 1.0f && !ds.train[i].mirrored) train_frames1 += ds.train[i].T;
    CHECK_INT(ds.val_frames, val_frames);
    CHECK_INT(train_frames1 + val_frames, all);
    CHECK(all > 30000);
    /* Every feature is finite and the legs are human (60..120 cm). */
    long bad = 0;
    for (int i = 0; i < ds.n_train; i++) {
        for (size_t k = 0; k < (size_t)ds.train[i].T * NN_FEAT; k++)
            bad += !isfinite(ds.train[i].feat[k]);
        CHECK(ds.train[i].leg > 60.0 && ds.train[i].leg < 120.0);
    }
    CHECK_INT(bad, 0);
    CHECK_INT(nn_dataset_stats(&ds, &err), 0);
    for (int c = 0; c < NN_FEAT; c++) CHECK(isfinite(ds.mean[c]) && ds.std[c] >= NN_STD_FLOOR);
    /* The connector's validation windows at the longest gap exist. */
    nn_winlist wl;
    int gaps[1] = {30};
    CHECK_INT(nn_data_enum_windows(ds.val_len, ds.n_val, 10, gaps, 1, 5, &wl, &err), 0);
    CHECK(wl.n > 500);
    nn_winlist_free(&wl);
    printf("174 files: %d train (%ld frames after augmentation), %d validation (%ld frames)\n",
           ds.n_train_files, ds.train_frames, ds.n_val_files, ds.val_frames);
    nn_dataset_free(&ds);
    nn_data_list_free(files, n);
    return check_summary("test_dataset_shared");
}
