/* The files `pnbridge train` writes beside the model: the epoch table
 * (CSV), the loss curves and the filter heat maps (hand-written SVG, no
 * dependencies).  See train.h. */
#include "model/train.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *stage_name(int s)
{
    return s == NN_STAGE_AE ? "ae" : "connector";
}

static FILE *open_out(const char *path, pnb_err *err)
{
    FILE *f = fopen(path, "w");
    if (!f) pnb_err_set(err, "%s: %s", path, strerror(errno));
    return f;
}

static int close_out(FILE *f, const char *path, pnb_err *err)
{
    int bad = ferror(f);
    if (fclose(f) != 0 || bad) return pnb_err_set(err, "%s: write failed", path);
    return 0;
}

int nn_write_train_csv(const char *path, const nn_train_log *log, pnb_err *err)
{
    FILE *f = open_out(path, err);
    if (!f) return -1;
    fputs("epoch,stage,train_loss,val_loss,time_s\n", f);
    for (int i = 0; i < log->n; i++) {
        const nn_epoch_row *r = &log->row[i];
        fprintf(f, "%d,%s,", r->epoch, stage_name(r->stage));
        if (isfinite(r->train_loss)) fprintf(f, "%.9g", r->train_loss);
        fprintf(f, ",%.9g,%.3f\n", r->val_loss, r->elapsed_s);
    }
    return close_out(f, path, err);
}

/* ---- loss curves ------------------------------------------------------------- */

enum { SVG_W = 760, PANEL_H = 320, PAD_L = 78, PAD_R = 24, PAD_T = 44, PAD_B = 46 };

typedef struct axes {
    double x0, y0, w, h;   /* plot area in px */
    double emax;           /* epoch range [0, emax] */
    double lmin, lmax;     /* log10 loss range */
} axes;

static double px_x(const axes *a, double epoch)
{
    return a->x0 + a->w * epoch / a->emax;
}

static double px_y(const axes *a, double loss)
{
    double l = log10(loss);
    return a->y0 + a->h * (1.0 - (l - a->lmin) / (a->lmax - a->lmin));
}

/* A polyline through the finite points of one column of a stage's rows. */
static void curve(FILE *f, const axes *a, const nn_train_log *log, int stage, int val,
                  const char *colour, const char *dash)
{
    fprintf(f, "<polyline fill=\"none\" stroke=\"%s\" stroke-width=\"2\"%s%s%s points=\"",
            colour, dash ? " stroke-dasharray=\"" : "", dash ? dash : "", dash ? "\"" : "");
    for (int i = 0; i < log->n; i++) {
        const nn_epoch_row *r = &log->row[i];
        double v = val ? r->val_loss : r->train_loss;
        if (r->stage != stage || !isfinite(v) || !(v > 0.0)) continue;
        fprintf(f, "%.1f,%.1f ", px_x(a, r->epoch), px_y(a, v));
    }
    fputs("\"/>\n", f);
}

static void x_ticks(FILE *f, const axes *a)
{
    static const int steps[] = {1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000};
    int step = steps[PNB_ARRAY_LEN(steps) - 1];
    for (size_t i = 0; i < PNB_ARRAY_LEN(steps); i++)
        if (a->emax / steps[i] <= 10.0) {
            step = steps[i];
            break;
        }
    for (int e = 0; e <= (int)a->emax; e += step) {
        double x = px_x(a, e);
        fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"#ddd\"/>\n"
                   "<text x=\"%.1f\" y=\"%.1f\" text-anchor=\"middle\">%d</text>\n",
                x, a->y0, x, a->y0 + a->h, x, a->y0 + a->h + 16, e);
    }
}

static void y_ticks(FILE *f, const axes *a)
{
    /* Mantissas per decade: 1, 2, 5 when the range spans a decade or
     * more, every digit when it is narrower. */
    static const int coarse[] = {1, 2, 5}, fine[] = {1, 2, 3, 4, 5, 6, 7, 8, 9};
    int wide = a->lmax - a->lmin >= 1.0;
    const int *mant = wide ? coarse : fine;
    int nm = wide ? 3 : 9;
    for (int d = (int)floor(a->lmin); d <= (int)ceil(a->lmax); d++)
        for (int i = 0; i < nm; i++) {
            double v = mant[i] * pow(10.0, d), l = log10(v);
            if (l < a->lmin - 1e-9 || l > a->lmax + 1e-9) continue;
            double y = px_y(a, v);
            fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"#ddd\"/>\n"
                       "<text x=\"%.1f\" y=\"%.1f\" text-anchor=\"end\">%.3g</text>\n",
                    a->x0, y, a->x0 + a->w, y, a->x0 - 6, y + 4, v);
        }
}

static void panel(FILE *f, const nn_train_log *log, int stage, double top)
{
    axes a = {PAD_L, top + PAD_T, SVG_W - PAD_L - PAD_R, PANEL_H - PAD_T - PAD_B, 1, 0, 0};
    double lo = INFINITY, hi = -INFINITY;
    for (int i = 0; i < log->n; i++) {
        const nn_epoch_row *r = &log->row[i];
        if (r->stage != stage) continue;
        if (r->epoch > a.emax) a.emax = r->epoch;
        double v[2] = {r->train_loss, r->val_loss};
        for (int k = 0; k < 2; k++)
            if (isfinite(v[k]) && v[k] > 0.0) {
                if (v[k] < lo) lo = v[k];
                if (v[k] > hi) hi = v[k];
            }
    }
    double herm = stage == NN_STAGE_CONNECTOR ? log->hermite_val : (double)NAN;
    if (isfinite(herm) && herm > 0.0) {
        if (herm < lo) lo = herm;
        if (herm > hi) hi = herm;
    }
    if (!isfinite(lo)) lo = hi = 1.0;
    a.lmin = log10(lo);
    a.lmax = log10(hi);
    double pad = 0.05 * (a.lmax - a.lmin) + 0.02;
    a.lmin -= pad;
    a.lmax += pad;
    const nn_stage_summary *st = &log->st[stage];
    fprintf(f, "<text x=\"%d\" y=\"%.1f\" font-size=\"15\" font-weight=\"bold\">%s</text>\n",
            PAD_L, top + 24,
            stage == NN_STAGE_AE ? "Autoencoder: mean squared reconstruction error"
                                 : "Connector: mean squared error over the gap");
    fprintf(f, "<rect x=\"%.1f\" y=\"%.1f\" width=\"%.1f\" height=\"%.1f\" fill=\"none\" "
               "stroke=\"#888\"/>\n", a.x0, a.y0, a.w, a.h);
    x_ticks(f, &a);
    y_ticks(f, &a);
    if (isfinite(herm) && herm > 0.0)
        fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"#777\" "
                   "stroke-width=\"1.5\" stroke-dasharray=\"6 4\"/>\n",
                a.x0, px_y(&a, herm), a.x0 + a.w, px_y(&a, herm));
    curve(f, &a, log, stage, 0, "#1f77b4", NULL);
    curve(f, &a, log, stage, 1, "#d62728", NULL);
    if (st->best_epoch >= 0 && isfinite(st->best_val) && st->best_val > 0.0)
        fprintf(f, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"5\" fill=\"none\" stroke=\"#000\" "
                   "stroke-width=\"1.5\"/>\n", px_x(&a, st->best_epoch), px_y(&a, st->best_val));
    /* Legend, top right inside the plot, on white so that no curve
     * crosses its text. */
    double lx = a.x0 + a.w - 250, ly = a.y0 + 16;
    fprintf(f, "<rect x=\"%.1f\" y=\"%.1f\" width=\"242\" height=\"%d\" fill=\"#fff\" "
               "fill-opacity=\"0.85\" stroke=\"#ccc\"/>\n", lx - 6, ly - 10,
            isfinite(herm) ? 58 : 40);
    fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"#1f77b4\" "
               "stroke-width=\"2\"/><text x=\"%.1f\" y=\"%.1f\">training%s</text>\n",
            lx, ly, lx + 24, ly, lx + 30, ly + 4,
            stage == NN_STAGE_AE ? " (with dropout and L1)" : "");
    ly += 18;
    fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"#d62728\" "
               "stroke-width=\"2\"/><text x=\"%.1f\" y=\"%.1f\">validation (o: best, kept)"
               "</text>\n", lx, ly, lx + 24, ly, lx + 30, ly + 4);
    if (isfinite(herm)) {
        ly += 18;
        fprintf(f, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"#777\" "
                   "stroke-width=\"1.5\" stroke-dasharray=\"6 4\"/><text x=\"%.1f\" y=\"%.1f\">"
                   "validation, Hermite fill</text>\n", lx, ly, lx + 24, ly, lx + 30, ly + 4);
    }
    fprintf(f, "<text x=\"%.1f\" y=\"%.1f\" text-anchor=\"middle\">epoch</text>\n",
            a.x0 + a.w / 2, a.y0 + a.h + 34);
    fprintf(f, "<text transform=\"translate(%.1f %.1f) rotate(-90)\" text-anchor=\"middle\">"
               "loss (standardised features, log scale)</text>\n", a.x0 - 58, a.y0 + a.h / 2);
}

int nn_write_loss_svg(const char *path, const nn_train_log *log, pnb_err *err)
{
    int stages[2], ns = 0;
    for (int s = 0; s < 2; s++)
        if (log->st[s].ran) stages[ns++] = s;
    FILE *f = open_out(path, err);
    if (!f) return -1;
    int H = PANEL_H * (ns ? ns : 1);
    fprintf(f, "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%d\" height=\"%d\" "
               "viewBox=\"0 0 %d %d\" font-family=\"sans-serif\" font-size=\"12\">\n"
               "<rect width=\"100%%\" height=\"100%%\" fill=\"#fff\"/>\n", SVG_W, H, SVG_W, H);
    for (int i = 0; i < ns; i++) panel(f, log, stages[i], (double)i * PANEL_H);
    if (ns == 0) fputs("<text x=\"20\" y=\"40\">no stage was trained</text>\n", f);
    fputs("</svg>\n", f);
    return close_out(f, path, err);
}

/* ---- filter heat maps ---------------------------------------------------------- */

double nn_near_zero_share(const float *w, size_t n, double rel_threshold)
{
    double mx = 0.0;
    for (size_t i = 0; i < n; i++)
        if (fabs((double)w[i]) > mx) mx = fabs((double)w[i]);
    if (n == 0 || mx == 0.0) return n ? 1.0 : 0.0;
    size_t k = 0;
    for (size_t i = 0; i < n; i++) k += fabs((double)w[i]) < rel_threshold * mx;
    return (double)k / (double)n;
}

enum { LEVELS = 16, CELL = 4, GAP_X = 22, GAP_Y = 46, COLS = 8, MARGIN = 40, TOP = 56 };

/* Diverging blue - white - red for level l in [-LEVELS, LEVELS]. */
static void level_colour(int l, char *buf, size_t cap)
{
    double t = fabs((double)l) / LEVELS;
    int r, g, b;
    if (l < 0) {
        r = (int)lround(255 - t * (255 - 33)), g = (int)lround(255 - t * (255 - 102));
        b = (int)lround(255 - t * (255 - 172));
    } else {
        r = (int)lround(255 - t * (255 - 178)), g = (int)lround(255 - t * (255 - 24));
        b = (int)lround(255 - t * (255 - 43));
    }
    snprintf(buf, cap, "#%02x%02x%02x", r, g, b);
}

typedef struct filt_norm {
    int index;
    double norm;
} filt_norm;

static int cmp_norm(const void *a, const void *b)
{
    const filt_norm *x = a, *y = b;
    if (x->norm != y->norm) return x->norm < y->norm ? 1 : -1;
    return x->index - y->index;
}

/* One filter (C, K) as runs of equal colour level, one path per level. */
static void filter_cells(FILE *f, const float *w, int C, int K, double wmax)
{
    for (int lev = -LEVELS; lev <= LEVELS; lev++) {
        if (lev == 0) continue;
        int any = 0;
        for (int c = 0; c < C; c++)
            for (int k = 0; k < K;) {
                int l = (int)lround((double)w[(size_t)c * K + k] / wmax * LEVELS);
                if (l != lev) {
                    k++;
                    continue;
                }
                int k1 = k + 1;
                while (k1 < K && (int)lround((double)w[(size_t)c * K + k1] / wmax * LEVELS) == lev)
                    k1++;
                if (!any) {
                    char col[16];
                    level_colour(lev, col, sizeof col);
                    fprintf(f, "<path fill=\"%s\" d=\"", col);
                    any = 1;
                }
                fprintf(f, "M%d %dh%dv1h-%dz", k, c, k1 - k, k1 - k);
                k = k1;
            }
        if (any) fputs("\"/>\n", f);
    }
}

int nn_write_filters_svg(const char *path, const float *w0, int m, int C, int K, int n_show,
                         double rel_threshold, double *near_zero, pnb_err *err)
{
    if (m < 1 || C < 1 || K < 1) return pnb_err_set(err, "%s: empty filter bank", path);
    if (n_show > m) n_show = m;
    if (n_show < 1) n_show = 1;
    size_t fs = (size_t)C * (size_t)K, n = (size_t)m * fs;
    filt_norm *fn = malloc((size_t)m * sizeof *fn);
    if (!fn) return pnb_err_set(err, "out of memory");
    double wmax = 0.0;
    for (int i = 0; i < m; i++) {
        double s = 0.0;
        for (size_t j = 0; j < fs; j++) {
            double v = (double)w0[(size_t)i * fs + j];
            s += v * v;
            if (fabs(v) > wmax) wmax = fabs(v);
        }
        fn[i].index = i;
        fn[i].norm = sqrt(s);
    }
    qsort(fn, (size_t)m, sizeof *fn, cmp_norm);
    if (wmax == 0.0) wmax = 1.0;
    double share = nn_near_zero_share(w0, n, rel_threshold);
    double share10 = nn_near_zero_share(w0, n, 10.0 * rel_threshold);
    if (near_zero) *near_zero = share;
    int cols = n_show < COLS ? n_show : COLS, rows = (n_show + cols - 1) / cols;
    int fw = K * CELL, fh = C * CELL;
    int W = 2 * MARGIN + cols * fw + (cols - 1) * GAP_X;
    int H = TOP + rows * (fh + GAP_Y) + 110;
    FILE *f = open_out(path, err);
    if (!f) {
        free(fn);
        return -1;
    }
    fprintf(f, "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%d\" height=\"%d\" "
               "viewBox=\"0 0 %d %d\" font-family=\"sans-serif\" font-size=\"11\">\n"
               "<rect width=\"100%%\" height=\"100%%\" fill=\"#fff\"/>\n", W, H, W, H);
    fprintf(f, "<text x=\"%d\" y=\"22\" font-size=\"15\" font-weight=\"bold\">Autoencoder "
               "filters W0: the %d of %d with the largest norm</text>\n", MARGIN, n_show, m);
    fprintf(f, "<text x=\"%d\" y=\"40\">each: %d frames across (time) by %d feature channels "
               "down (0-2 hip velocity, 3 yaw rate, then x y z of joints 1-20); red positive, "
               "blue negative, scale +-%.3g</text>\n", MARGIN, K, C, wmax);
    for (int i = 0; i < n_show; i++) {
        int r = i / cols, c = i % cols;
        int x = MARGIN + c * (fw + GAP_X), y = TOP + 16 + r * (fh + GAP_Y);
        fprintf(f, "<text x=\"%d\" y=\"%d\">#%d  |w| %.3f</text>\n", x, y - 5, fn[i].index,
                fn[i].norm);
        fprintf(f, "<rect x=\"%d\" y=\"%d\" width=\"%d\" height=\"%d\" fill=\"#fff\" "
                   "stroke=\"#999\"/>\n", x, y, fw, fh);
        fprintf(f, "<g transform=\"translate(%d %d) scale(%d)\">\n", x, y, CELL);
        filter_cells(f, w0 + (size_t)fn[i].index * fs, C, K, wmax);
        fputs("</g>\n", f);
    }
    /* Colour bar and the sparsity line. */
    int by = TOP + rows * (fh + GAP_Y) + 10;
    for (int l = -LEVELS; l <= LEVELS; l++) {
        char col[16];
        level_colour(l, col, sizeof col);
        fprintf(f, "<rect x=\"%d\" y=\"%d\" width=\"8\" height=\"12\" fill=\"%s\"/>\n",
                MARGIN + 60 + 8 * (l + LEVELS), by, col);
    }
    fprintf(f, "<text x=\"%d\" y=\"%d\" text-anchor=\"end\">%.3g</text>\n"
               "<text x=\"%d\" y=\"%d\">+%.3g</text>\n", MARGIN + 56, by + 10, -wmax,
            MARGIN + 64 + 8 * (2 * LEVELS + 1), by + 10, wmax);
    fprintf(f, "<text x=\"%d\" y=\"%d\" font-size=\"13\">Near-zero weights (|w| &lt; %g x "
               "max|w| = %.3g): %.1f%% of all %zu weights of W0 (%d x %d x %d); "
               "below %g x max|w|: %.1f%%</text>\n", MARGIN, by + 40, rel_threshold,
            rel_threshold * wmax, 100.0 * share, n, m, C, K, 10.0 * rel_threshold,
            100.0 * share10);
    fprintf(f, "<text x=\"%d\" y=\"%d\">This share measures the sparsity that the L1 term of "
               "the autoencoder loss (alpha x mean|W0|) aims for.</text>\n", MARGIN, by + 60);
    fputs("</svg>\n", f);
    free(fn);
    return close_out(f, path, err);
}
