/* The camera image's frames as PNG files, in C: the same bytes as ImageEncoder's Python encoder.
 *
 * cosim/record/image.py is the reference and says why the format is built this way. In short: the
 * frame is the background (passed in once, with each of its rows already a deflate segment ended by
 * a full flush) plus a few anti-aliased marks; only the rows the marks touch are written anew, as
 * stored deflate blocks, one segment per run of touched rows, and the stream's Adler-32 is the background's
 * corrected by the pixels the marks changed. Every floating-point step below is the one the NumPy
 * code takes, in the same order (no contraction into fused multiply-adds: built with
 * -ffp-contract=off), so the pixels, and therefore the bytes, are equal.
 *
 * An encoder is one image size's state: image_new copies what it needs, image_png encodes a frame
 * (one call at a time per encoder; encoders are independent), image_free releases it. Nothing here
 * touches Python, so ctypes runs it without the GIL.
 */

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <zlib.h>

#define EXPORT __attribute__((visibility("default")))

#define ADLER_BASE 65521
#define STORED_MAX 65535                /* bytes a stored deflate block holds at most */
#define MAX_SIDE (1 << 24)              /* px: larger images are refused (see restore) */
#define HEAD_BYTES (8 + 25 + 8 + 2)     /* signature, IHDR chunk, IDAT length and type, zlib header */
#define TAIL_BYTES (2 + 4 + 4 + 12)     /* final empty block, Adler-32, IDAT's CRC, IEND chunk */

/* How a mark's coverage of a pixel falls with the distance d (px) of the pixel's centre from the
 * mark's centre: a disc covers edge - d, a ring edge - |d - radius| (clipped to [0, 1]), times peak.
 * reach: no pixel further than this (px) is touched. */
typedef struct {
    double edge, radius, reach;
    int64_t peak;                       /* a grey level, 0 to 255 */
    int ring;
} Shape;

typedef struct {
    int64_t width, height, stride;      /* stride: a scanline's bytes, its filter byte then its pixels */
    uint8_t *background;                /* height x stride scanlines */
    uint8_t *work;                      /* the same; holds a frame's marks only inside image_png */
    uint8_t *segments;                  /* the background rows' deflate segments, back to back */
    int64_t *offsets;                   /* height + 1: row y's segment is [offsets[y], offsets[y + 1]) */
    uLong *crcs;                        /* height + 1: the CRC-32 of segments [0, offsets[y]) */
    int64_t *first, *end;               /* per row, the columns a frame's marks touched: [first, end) */
    double *scratch;                    /* width doubles, for draw */
    int64_t sum, weighted;              /* the background's Adler-32 sums: sum(d_i), sum((n - i) d_i) */
    Shape disc, ring;
} Encoder;

static void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24);
    p[1] = (uint8_t)(v >> 16);
    p[2] = (uint8_t)(v >> 8);
    p[3] = (uint8_t)v;
}

static void put_chunk_crc(uint8_t *chunk, uint32_t length)      /* chunk: its length field */
{
    put32(chunk, length);
    put32(chunk + 8 + length, (uint32_t)crc32(0L, chunk + 4, (uInt)(4 + length)));
}

EXPORT void image_free(Encoder *e)
{
    if (e == NULL)
        return;
    free(e->background);
    free(e->work);
    free(e->segments);
    free(e->offsets);
    free(e->crcs);
    free(e->first);
    free(e->end);
    free(e->scratch);
    free(e);
}

/* An encoder of width x height frames over `scanlines` (height x (width + 1) bytes), whose row y is
 * compressed as segments[offsets[y], offsets[y + 1]); the two shapes as doubles {edge, radius,
 * reach, peak} (a disc's radius is unused). NULL when memory or zlib fails, or a side is 2^24 px
 * or more. */
EXPORT Encoder *image_new(int64_t width, int64_t height, const uint8_t *scanlines, const uint8_t *segments,
                          const int64_t *offsets, const double *disc, const double *ring)
{
    Encoder *e = calloc(1, sizeof *e);
    if (e == NULL || width < 1 || height < 1 || width >= MAX_SIDE || height >= MAX_SIDE)
        goto fail;
    e->width = width;
    e->height = height;
    e->stride = width + 1;
    size_t bytes = (size_t)(height * e->stride), seg_bytes = (size_t)(offsets[height] - offsets[0]);
    e->background = malloc(bytes);
    e->work = malloc(bytes);
    e->segments = malloc(seg_bytes ? seg_bytes : 1);
    e->offsets = malloc((size_t)(height + 1) * sizeof *e->offsets);
    e->crcs = malloc((size_t)(height + 1) * sizeof *e->crcs);
    e->first = malloc((size_t)height * sizeof *e->first);
    e->end = malloc((size_t)height * sizeof *e->end);
    e->scratch = malloc((size_t)width * sizeof *e->scratch);
    if (!e->background || !e->work || !e->segments || !e->offsets || !e->crcs || !e->first || !e->end || !e->scratch)
        goto fail;
    memcpy(e->background, scanlines, bytes);
    memcpy(e->work, scanlines, bytes);
    memcpy(e->segments, segments + offsets[0], seg_bytes);
    for (int64_t y = 0; y <= height; y++)
        e->offsets[y] = offsets[y] - offsets[0];
    e->crcs[0] = crc32(0L, Z_NULL, 0);
    for (int64_t y = 0; y < height; y++)
        e->crcs[y + 1] = crc32(e->crcs[y], e->segments + e->offsets[y], (uInt)(e->offsets[y + 1] - e->offsets[y]));
    for (int64_t y = 0; y < height; y++) {
        e->first[y] = width;
        e->end[y] = 0;
    }
    int64_t n = height * e->stride;
    for (int64_t y = 0; y < height; y++) {      /* as in restore: row by row, one modulo a row */
        const uint8_t *row = scanlines + y * e->stride;
        int64_t row_sum = 0, row_moment = 0;
        for (int64_t x = 0; x < e->stride; x++) {
            row_sum += row[x];
            row_moment += x * row[x];
        }
        e->sum = (e->sum + row_sum) % ADLER_BASE;
        e->weighted = (e->weighted + (n - y * e->stride) % ADLER_BASE * (row_sum % ADLER_BASE)
                       - row_moment % ADLER_BASE) % ADLER_BASE;
    }
    e->disc = (Shape){disc[0], disc[1], disc[2], (int64_t)disc[3], 0};
    e->ring = (Shape){ring[0], ring[1], ring[2], (int64_t)ring[3], 1};
    return e;
fail:
    image_free(e);
    return NULL;
}

/* The bytes image_png may write at most: the background's segments plus every row as stored
 * blocks (a 5-byte head per STORED_MAX bytes, at least one per run of rows). */
EXPORT int64_t image_capacity(Encoder *e)
{
    int64_t rows = e->height * e->stride;
    return HEAD_BYTES + e->offsets[e->height] + rows + 5 * (rows / STORED_MAX + e->height + 1) + TAIL_BYTES;
}

/* floor/ceil of a box edge, then clipped to [0, limit] in double: a mark far off the image (or at a
 * coordinate no integer can hold) clips like Python's integers would, with no overflow. */
static int64_t clip_edge(double v, int64_t limit)
{
    return v <= 0.0 ? 0 : v >= (double)limit ? limit : (int64_t)v;
}

/* rint(v) for 0 <= v < 2^51 in the default rounding mode (to nearest, ties to even, as NumPy's
 * rint): adding 1.5 * 2^52 leaves no fraction bits, so the sum is rounded to an integer. Not folded
 * away: without -ffast-math the compiler keeps floating-point sums as written. */
static double round_even(double v)
{
    const double shift = 6755399441055744.0;
    return (v + shift) - shift;
}

/* How much of a pixel d px from a mark's centre the mark covers, as a grey level: the NumPy
 * encoder's rint(clip(edge - d, 0, 1) * peak) (for a ring, |d - radius| for d). Clipped after the
 * rounding, in integers, which gives the same level (rounding is monotone and peak an integer) and
 * no branch. */
static int64_t disc_level(double d, double edge, int64_t peak)
{
    int64_t level = (int64_t)round_even((edge - d) * (double)peak);
    level = level < 0 ? 0 : level;
    return level > peak ? peak : level;
}

static int64_t ring_level(double d, double edge, double radius, int64_t peak)
{
    return disc_level(fabs(d - radius), edge, peak);
}

/* Pixels [k0, k1) of a mark's row (row: its first, dx2: the columns' squared distances from the
 * centre, dy2: the row's) at their coverage, where it beats what the row holds. */
static void draw_span(uint8_t *row, const double *dx2, int64_t k0, int64_t k1, double dy2, const Shape *s)
{
    /* locals, not s->..., in the loop: a store through uint8_t * may alias anything, so the
     * compiler would reload every field after each pixel */
    const double edge = s->edge, radius = s->radius;
    const int64_t peak = s->peak;
    const int ring = s->ring;
    for (int64_t k = k0; k < k1; k++) {
        double d = sqrt(dy2 + dx2[k]);
        uint8_t v = (uint8_t)(ring ? ring_level(d, edge, radius, peak) : disc_level(d, edge, peak));
        row[k] = v > row[k] ? v : row[k];
    }
}

static int64_t clip_index(double v, int64_t n)
{
    return v <= 0.0 ? 0 : v >= (double)n ? n : (int64_t)v;
}

/* Draw one mark centred at (cx, cy) px into the work frame and widen the touched rows' spans to its
 * box (the NumPy encoder's: the rows and columns it compresses anew and restores). Inside the box
 * only pixels that can be covered are computed: those less than `outer` (+1 px) from the centre,
 * and for a ring not less than its inner edge (-1 px); the others' coverage is 0, which changes
 * nothing, and the pixel margin is far beyond any rounding. Non-finite centres draw nothing (the
 * NumPy encoder skips them too). */
static void draw(Encoder *e, const Shape *s, double cx, double cy)
{
    if (!isfinite(cx) || !isfinite(cy))
        return;
    int64_t x0 = clip_edge(floor(cx - s->reach) - 1.0, e->width), x1 = clip_edge(ceil(cx + s->reach) + 1.0, e->width);
    int64_t y0 = clip_edge(floor(cy - s->reach) - 1.0, e->height), y1 = clip_edge(ceil(cy + s->reach) + 1.0, e->height);
    if (x0 >= x1 || y0 >= y1)
        return;
    const int64_t n = x1 - x0;
    const double outer = s->ring ? s->radius + s->edge : s->edge, inner = s->ring ? s->radius - s->edge : 0.0;
    const double centre = cx - 0.5 - (double)x0;     /* the centre's column, counted from x0 */
    double *dx2 = e->scratch;           /* the columns' squared distances, once per mark */
    for (int64_t k = 0; k < n; k++) {
        double dx = (double)(x0 + k) + (0.5 - cx);
        dx2[k] = dx * dx;
    }
    for (int64_t y = y0; y < y1; y++) {
        double dy = (double)y + (0.5 - cy), dy2 = dy * dy;
        uint8_t *row = e->work + y * e->stride + 1 + x0;
        /* the squared half-chords of the outer edge's circle and the inner's on this row */
        double chord2 = outer * outer - dy2, hole2 = inner * inner - dy2;
        if (chord2 > 0.0) {
            double w = sqrt(chord2) + 1.0, h = hole2 > 0.0 ? sqrt(hole2) - 1.0 : 0.0;
            int64_t k0 = clip_index(floor(centre - w), n), k1 = clip_index(ceil(centre + w) + 1.0, n);
            int64_t h0 = k1, h1 = k1;   /* the hole's columns [h0, h1) within [k0, k1) */
            if (h > 0.0) {
                h0 = clip_index(ceil(centre - h), n);
                h1 = clip_index(floor(centre + h) + 1.0, n);
                h0 = h0 < k0 ? k0 : h0 > k1 ? k1 : h0;
                h1 = h1 < h0 ? h0 : h1 > k1 ? k1 : h1;
            }
            draw_span(row, dx2, k0, h0, dy2, s);
            draw_span(row, dx2, h1, k1, dy2, s);
        }
        if (x0 < e->first[y])
            e->first[y] = x0;
        if (x1 > e->end[y])
            e->end[y] = x1;
    }
}

/* rows [y0, y1) of the work frame as stored deflate blocks at out (image.py's _stored): each a
 * zero head byte (not final, stored; the segment is byte-aligned), its length and the length's
 * complement (little-endian), then up to STORED_MAX bytes as they are. Its length, or -1 when it
 * does not fit in `room` bytes. */
static int64_t stored_rows(const Encoder *e, int64_t y0, int64_t y1, uint8_t *out, int64_t room)
{
    const uint8_t *data = e->work + y0 * e->stride;
    int64_t left = (y1 - y0) * e->stride, pos = 0;
    while (left > 0) {
        int64_t n = left < STORED_MAX ? left : STORED_MAX;
        if (pos + 5 + n > room)
            return -1;
        out[pos] = 0;
        out[pos + 1] = (uint8_t)n;
        out[pos + 2] = (uint8_t)(n >> 8);
        out[pos + 3] = (uint8_t)~n;
        out[pos + 4] = (uint8_t)(~n >> 8);
        memcpy(out + pos + 5, data, (size_t)n);
        pos += 5 + n;
        data += n;
        left -= n;
    }
    return pos;
}

/* Undo rows [y0, y1)'s marks, adding what they changed to the Adler-32 sums: row by row, the
 * changes c_x at scanline offset base + x weigh n - base - x, so the row adds
 * (n - base) sum(c_x) - sum(x c_x); no product overflows for widths below 2^24. */
static void restore(Encoder *e, int64_t y0, int64_t y1, int64_t *sum, int64_t *weighted)
{
    const int64_t n = e->height * e->stride;
    uint8_t *const work = e->work;
    const uint8_t *const background = e->background;
    for (int64_t y = y0; y < y1; y++) {
        const int64_t base = y * e->stride + 1, first = e->first[y], end = e->end[y];
        int64_t row_sum = 0, row_moment = 0;
        for (int64_t x = first; x < end; x++) {
            int64_t change = (int64_t)work[base + x] - background[base + x];
            row_sum += change;
            row_moment += x * change;
        }
        memcpy(work + base + first, background + base + first, (size_t)(end - first));
        *sum += row_sum;
        *weighted = (*weighted + (n - base) % ADLER_BASE * (row_sum % ADLER_BASE) - row_moment % ADLER_BASE)
                    % ADLER_BASE;
        e->first[y] = e->width;
        e->end[y] = 0;
    }
}

static int64_t mod_adler(int64_t v)
{
    v %= ADLER_BASE;
    return v < 0 ? v + ADLER_BASE : v;
}

/* Append the background's segments of rows [y0, y1) at out + *pos; *crc, the CRC-32 of what the
 * IDAT chunk holds so far, then covers them too, from the prefixes' CRCs (crc32_combine: the CRC of
 * A B is M(|B|) crc(A) ^ crc(B), so that of S B is M(|B|) (crc(S) ^ crcs[y0]) ^ crcs[y1]) rather
 * than by reading them again. */
static void put_background(const Encoder *e, int64_t y0, int64_t y1, uint8_t *out, int64_t *pos, uLong *crc)
{
    int64_t bytes = e->offsets[y1] - e->offsets[y0];
    memcpy(out + *pos, e->segments + e->offsets[y0], (size_t)bytes);
    *pos += bytes;
    *crc = crc32_combine(*crc ^ e->crcs[y0], e->crcs[y1], (z_off_t)bytes);
}

/* The PNG of the frame with tool marks (discs) and target marks (rings) at the given (x, y) px pairs,
 * written to out; its length, or -1 when `capacity` (image_capacity is enough) is too small. */
EXPORT int64_t image_png(Encoder *e, const double *tool, int64_t n_tool, const double *target, int64_t n_target,
                         uint8_t *out, int64_t capacity)
{
    static const uint8_t signature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    static const uint8_t iend[12] = {0, 0, 0, 0, 'I', 'E', 'N', 'D', 0xae, 0x42, 0x60, 0x82};
    const int64_t height = e->height, n = height * e->stride;
    if (capacity < HEAD_BYTES + e->offsets[height] + TAIL_BYTES)
        return -1;
    for (int64_t k = 0; k < n_tool; k++)
        draw(e, &e->disc, tool[2 * k], tool[2 * k + 1]);
    for (int64_t k = 0; k < n_target; k++)
        draw(e, &e->ring, target[2 * k], target[2 * k + 1]);

    memcpy(out, signature, 8);
    memcpy(out + 12, "IHDR", 4);
    put32(out + 16, (uint32_t)e->width);
    put32(out + 20, (uint32_t)height);
    memcpy(out + 24, "\x08\x00\x00\x00\x00", 5);       /* 8 bits, grey, deflate, no filter, no interlace */
    put_chunk_crc(out + 8, 13);
    uint8_t *idat = out + 33;
    memcpy(idat + 4, "IDAT\x78\x01", 6);               /* zlib header: deflate, 32 kB window, fastest */
    uLong crc = crc32(0L, idat + 4, 6);
    int64_t pos = HEAD_BYTES, sum = e->sum, weighted = e->weighted, done = 0, failed = 0;
    for (int64_t y = 0; y < height;) {
        if (e->end[y] == 0) {
            y++;
            continue;
        }
        int64_t y1 = y;                 /* rows [y, y1): a run of touched rows, one segment */
        while (y1 < height && e->end[y1] > 0)
            y1++;
        put_background(e, done, y, out, &pos, &crc);
        int64_t made = failed ? -1 : stored_rows(e, y, y1, out + pos, capacity - pos - TAIL_BYTES
                                                  - (e->offsets[height] - e->offsets[y1]));
        failed |= made < 0;
        if (made > 0) {
            crc = crc32(crc, out + pos, (uInt)made);
            pos += made;
        }
        restore(e, y, y1, &sum, &weighted);     /* always: the next frame starts from the background */
        done = y = y1;
    }
    if (failed)
        return -1;
    put_background(e, done, height, out, &pos, &crc);
    out[pos] = 0x03;                    /* an empty final block, fixed codes: 1, 01, end of block */
    out[pos + 1] = 0x00;
    put32(out + pos + 2, (uint32_t)(mod_adler(n + weighted) << 16 | mod_adler(1 + sum)));
    crc = crc32(crc, out + pos, 6);
    pos += 6;
    put32(idat, (uint32_t)(pos - 33 - 8));
    put32(out + pos, (uint32_t)crc);
    pos += 4;
    memcpy(out + pos, iend, 12);
    return pos + 12;
}

/* Frames one after another into out, frame k with n_tool[k] tool marks and n_target[k] target marks
 * taken in turn from tool and target ((x, y) px pairs), its PNG's length in lengths[k]. It stops
 * before a frame when less than image_capacity is left; returns the frames written. One call for a
 * batch, so that a thread encoding them needs the GIL once, not once a frame. */
EXPORT int64_t image_png_frames(Encoder *e, int64_t frames, const double *tool, const int64_t *n_tool,
                                const double *target, const int64_t *n_target, uint8_t *out, int64_t capacity,
                                int64_t *lengths)
{
    const int64_t need = image_capacity(e);
    int64_t pos = 0, k = 0;
    for (; k < frames && capacity - pos >= need; k++) {
        int64_t made = image_png(e, tool, n_tool[k], target, n_target[k], out + pos, capacity - pos);
        if (made < 0)
            break;
        lengths[k] = made;
        pos += made;
        tool += 2 * n_tool[k];
        target += 2 * n_target[k];
    }
    return k;
}
