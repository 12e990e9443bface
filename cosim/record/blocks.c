/* The instance channels' block messages in C: the same bytes as InstanceSchema.encode's NumPy code.
 *
 * cosim/record/instance_schema.py is the reference and says what a block is: one protobuf message
 * of `rows` points, every field a packed repeated column behind its tag and length (t_ns as
 * sfixed64 first, then each logged variable as double, sfixed64 or bool). Python lays a message
 * out once per size (its template: the prefixes set, the values zero) and describes each value
 * column, one per field element: where its first value goes in a message, how far apart its
 * points are, which column of the logged rows it comes from and its kind. Here every message is
 * the template with the columns filled in, one pass over the rows. Nothing here touches Python, so
 * ctypes runs it without the GIL.
 *
 * The protobuf wire form is little-endian; so are the machines this builds on (x86-64, arm64),
 * and the values are copied as they lie in memory.
 */

#include <math.h>
#include <stdint.h>
#include <string.h>

#define EXPORT __attribute__((visibility("default")))

enum { KIND_TIME = 0, KIND_DOUBLE = 1, KIND_SFIXED64 = 2, KIND_BOOL = 3 };    /* blocks.KINDS */

/* Messages m = 0 .. n-1 of `rows` points each into out (n x size bytes), from the times (int64 ns,
 * n * rows) and the logged rows (n * rows x width doubles, row-major): column c's value of point r
 * of message m goes to out + m * size + offset[c] + r * stride[c], taken from the time (KIND_TIME)
 * or from values[(m * rows + r) * width + source[c]]: as it is (double), truncated toward zero
 * (sfixed64; a value beyond int64 or not a number, which the log refuses before, as INT64_MIN,
 * NumPy's answer) or 1 where not zero (bool, one byte). */
EXPORT void blocks_encode(int64_t n, int64_t rows, const int64_t *times, const double *values, int64_t width,
                          const uint8_t *template_, int64_t size, int64_t columns, const int64_t *source,
                          const int64_t *offset, const int64_t *stride, const int32_t *kind, uint8_t *out)
{
    for (int64_t m = 0; m < n; m++) {
        uint8_t *message = out + m * size;
        memcpy(message, template_, (size_t)size);
        const int64_t *t = times + m * rows;
        const double *row = values + m * rows * width;
        for (int64_t c = 0; c < columns; c++) {
            uint8_t *at = message + offset[c];
            const int64_t step = stride[c];
            const double *v = row + source[c];
            switch (kind[c]) {
            case KIND_TIME:
                for (int64_t r = 0; r < rows; r++, at += step)
                    memcpy(at, t + r, 8);
                break;
            case KIND_DOUBLE:
                for (int64_t r = 0; r < rows; r++, at += step, v += width)
                    memcpy(at, v, 8);
                break;
            case KIND_SFIXED64:
                for (int64_t r = 0; r < rows; r++, at += step, v += width) {
                    int64_t i = (isfinite(*v) && fabs(*v) < 9223372036854775808.0) ? (int64_t)*v : INT64_MIN;
                    memcpy(at, &i, 8);
                }
                break;
            default:
                for (int64_t r = 0; r < rows; r++, at += step, v += width)
                    *at = *v != 0.0;
            }
        }
    }
}
