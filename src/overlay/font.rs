//! A small built-in 5x7 bitmap font for ASCII 32..=126, drawn for pickcell's overlay pictures.
//!
//! Each glyph is written as seven rows of five cells, `#` set and `.` clear, and turned into bits
//! at compile time (a malformed row fails the build). Bit 4 of a row is the leftmost column.
//! Characters outside the table are drawn as `?`.

/// Glyph width in pixels (before scaling).
pub const GLYPH_W: u32 = 5;
/// Glyph height in pixels (before scaling).
pub const GLYPH_H: u32 = 7;
/// Horizontal advance from one character to the next (glyph plus one blank column).
pub const ADVANCE_X: u32 = GLYPH_W + 1;
/// Vertical advance from one line to the next (glyph plus two blank rows).
pub const ADVANCE_Y: u32 = GLYPH_H + 2;

/// The first character in the table (space).
const FIRST: u8 = 32;
/// The last character in the table (tilde).
const LAST: u8 = 126;

/// Turns a `"rrrrr|rrrrr|..."` pattern of seven rows into row bits, at compile time.
const fn glyph(pattern: &str) -> [u8; 7] {
    let bytes = pattern.as_bytes();
    assert!(bytes.len() == 7 * 5 + 6, "a glyph is seven rows of five cells");
    let mut rows = [0u8; 7];
    let mut r = 0;
    while r < 7 {
        let mut c = 0;
        while c < 5 {
            match bytes[r * 6 + c] {
                b'#' => rows[r] |= 1 << (4 - c),
                b'.' => {}
                _ => panic!("glyph cells are '#' or '.'"),
            }
            c += 1;
        }
        assert!(
            r == 6 || bytes[r * 6 + 5] == b'|',
            "glyph rows are separated by '|'"
        );
        r += 1;
    }
    rows
}

/// Rows of the glyphs for ASCII 32..=126, in order.
const FONT: [[u8; 7]; (LAST - FIRST + 1) as usize] = [
    glyph(".....|.....|.....|.....|.....|.....|....."), // ' '
    glyph("..#..|..#..|..#..|..#..|..#..|.....|..#.."), // !
    glyph(".#.#.|.#.#.|.....|.....|.....|.....|....."), // "
    glyph(".#.#.|.#.#.|#####|.#.#.|#####|.#.#.|.#.#."), // #
    glyph("..#..|.####|#.#..|.###.|..#.#|####.|..#.."), // $
    glyph("##..#|##..#|...#.|..#..|.#...|#..##|#..##"), // %
    glyph(".##..|#..#.|#.#..|.#...|#.#.#|#..#.|.##.#"), // &
    glyph("..#..|..#..|.....|.....|.....|.....|....."), // '
    glyph("...#.|..#..|.#...|.#...|.#...|..#..|...#."), // (
    glyph(".#...|..#..|...#.|...#.|...#.|..#..|.#..."), // )
    glyph(".....|..#..|#.#.#|.###.|#.#.#|..#..|....."), // *
    glyph(".....|..#..|..#..|#####|..#..|..#..|....."), // +
    glyph(".....|.....|.....|.....|.##..|..#..|.#..."), // ,
    glyph(".....|.....|.....|#####|.....|.....|....."), // -
    glyph(".....|.....|.....|.....|.....|.##..|.##.."), // .
    glyph("....#|....#|...#.|..#..|.#...|#....|#...."), // /
    glyph(".###.|#...#|#..##|#.#.#|##..#|#...#|.###."), // 0
    glyph("..#..|.##..|..#..|..#..|..#..|..#..|.###."), // 1
    glyph(".###.|#...#|....#|...#.|..#..|.#...|#####"), // 2
    glyph("####.|....#|....#|.###.|....#|....#|####."), // 3
    glyph("...#.|..##.|.#.#.|#..#.|#####|...#.|...#."), // 4
    glyph("#####|#....|####.|....#|....#|#...#|.###."), // 5
    glyph("..##.|.#...|#....|####.|#...#|#...#|.###."), // 6
    glyph("#####|....#|...#.|..#..|.#...|.#...|.#..."), // 7
    glyph(".###.|#...#|#...#|.###.|#...#|#...#|.###."), // 8
    glyph(".###.|#...#|#...#|.####|....#|...#.|.##.."), // 9
    glyph(".....|.##..|.##..|.....|.##..|.##..|....."), // :
    glyph(".....|.##..|.##..|.....|.##..|..#..|.#..."), // ;
    glyph("...#.|..#..|.#...|#....|.#...|..#..|...#."), // <
    glyph(".....|.....|#####|.....|#####|.....|....."), // =
    glyph(".#...|..#..|...#.|....#|...#.|..#..|.#..."), // >
    glyph(".###.|#...#|....#|...#.|..#..|.....|..#.."), // ?
    glyph(".###.|#...#|#.###|#.#.#|#.###|#....|.####"), // @
    glyph(".###.|#...#|#...#|#####|#...#|#...#|#...#"), // A
    glyph("####.|#...#|#...#|####.|#...#|#...#|####."), // B
    glyph(".###.|#...#|#....|#....|#....|#...#|.###."), // C
    glyph("###..|#..#.|#...#|#...#|#...#|#..#.|###.."), // D
    glyph("#####|#....|#....|####.|#....|#....|#####"), // E
    glyph("#####|#....|#....|####.|#....|#....|#...."), // F
    glyph(".###.|#...#|#....|#.###|#...#|#...#|.####"), // G
    glyph("#...#|#...#|#...#|#####|#...#|#...#|#...#"), // H
    glyph(".###.|..#..|..#..|..#..|..#..|..#..|.###."), // I
    glyph("..###|...#.|...#.|...#.|...#.|#..#.|.##.."), // J
    glyph("#...#|#..#.|#.#..|##...|#.#..|#..#.|#...#"), // K
    glyph("#....|#....|#....|#....|#....|#....|#####"), // L
    glyph("#...#|##.##|#.#.#|#.#.#|#...#|#...#|#...#"), // M
    glyph("#...#|#...#|##..#|#.#.#|#..##|#...#|#...#"), // N
    glyph(".###.|#...#|#...#|#...#|#...#|#...#|.###."), // O
    glyph("####.|#...#|#...#|####.|#....|#....|#...."), // P
    glyph(".###.|#...#|#...#|#...#|#.#.#|#..#.|.##.#"), // Q
    glyph("####.|#...#|#...#|####.|#.#..|#..#.|#...#"), // R
    glyph(".####|#....|#....|.###.|....#|....#|####."), // S
    glyph("#####|..#..|..#..|..#..|..#..|..#..|..#.."), // T
    glyph("#...#|#...#|#...#|#...#|#...#|#...#|.###."), // U
    glyph("#...#|#...#|#...#|#...#|#...#|.#.#.|..#.."), // V
    glyph("#...#|#...#|#...#|#.#.#|#.#.#|#.#.#|.#.#."), // W
    glyph("#...#|#...#|.#.#.|..#..|.#.#.|#...#|#...#"), // X
    glyph("#...#|#...#|.#.#.|..#..|..#..|..#..|..#.."), // Y
    glyph("#####|....#|...#.|..#..|.#...|#....|#####"), // Z
    glyph(".###.|.#...|.#...|.#...|.#...|.#...|.###."), // [
    glyph("#....|#....|.#...|..#..|...#.|....#|....#"), // backslash
    glyph(".###.|...#.|...#.|...#.|...#.|...#.|.###."), // ]
    glyph("..#..|.#.#.|#...#|.....|.....|.....|....."), // ^
    glyph(".....|.....|.....|.....|.....|.....|#####"), // _
    glyph(".#...|..#..|.....|.....|.....|.....|....."), // `
    glyph(".....|.....|.###.|....#|.####|#...#|.####"), // a
    glyph("#....|#....|#.##.|##..#|#...#|#...#|####."), // b
    glyph(".....|.....|.###.|#....|#....|#...#|.###."), // c
    glyph("....#|....#|.##.#|#..##|#...#|#...#|.####"), // d
    glyph(".....|.....|.###.|#...#|#####|#....|.###."), // e
    glyph("..##.|.#..#|.#...|###..|.#...|.#...|.#..."), // f
    glyph(".....|.####|#...#|#...#|.####|....#|.###."), // g
    glyph("#....|#....|#.##.|##..#|#...#|#...#|#...#"), // h
    glyph("..#..|.....|.##..|..#..|..#..|..#..|.###."), // i
    glyph("...#.|.....|..##.|...#.|...#.|#..#.|.##.."), // j
    glyph("#....|#....|#..#.|#.#..|##...|#.#..|#..#."), // k
    glyph(".##..|..#..|..#..|..#..|..#..|..#..|.###."), // l
    glyph(".....|.....|##.#.|#.#.#|#.#.#|#...#|#...#"), // m
    glyph(".....|.....|#.##.|##..#|#...#|#...#|#...#"), // n
    glyph(".....|.....|.###.|#...#|#...#|#...#|.###."), // o
    glyph(".....|.....|####.|#...#|####.|#....|#...."), // p
    glyph(".....|.....|.##.#|#..##|.####|....#|....#"), // q
    glyph(".....|.....|#.##.|##..#|#....|#....|#...."), // r
    glyph(".....|.....|.###.|#....|.###.|....#|####."), // s
    glyph(".#...|.#...|###..|.#...|.#...|.#..#|..##."), // t
    glyph(".....|.....|#...#|#...#|#...#|#..##|.##.#"), // u
    glyph(".....|.....|#...#|#...#|#...#|.#.#.|..#.."), // v
    glyph(".....|.....|#...#|#...#|#.#.#|#.#.#|.#.#."), // w
    glyph(".....|.....|#...#|.#.#.|..#..|.#.#.|#...#"), // x
    glyph(".....|.....|#...#|#...#|.####|....#|.###."), // y
    glyph(".....|.....|#####|...#.|..#..|.#...|#####"), // z
    glyph("...#.|..#..|..#..|.#...|..#..|..#..|...#."), // {
    glyph("..#..|..#..|..#..|..#..|..#..|..#..|..#.."), // |
    glyph(".#...|..#..|..#..|...#.|..#..|..#..|.#..."), // }
    glyph(".....|.....|.#...|#.#.#|...#.|.....|....."), // ~
];

/// The seven rows of `c`'s glyph (bit 4 = leftmost column); `?` for characters outside
/// ASCII 32..=126.
pub fn glyph_rows(c: char) -> [u8; 7] {
    let code = u32::from(c);
    let index = if (u32::from(FIRST)..=u32::from(LAST)).contains(&code) {
        code - u32::from(FIRST)
    } else {
        u32::from(b'?' - FIRST)
    };
    FONT[index as usize]
}

/// Whether cell `(col, row)` of `c`'s glyph is set (`false` outside the 5x7 cell).
pub fn glyph_pixel(c: char, col: u32, row: u32) -> bool {
    col < GLYPH_W && row < GLYPH_H && glyph_rows(c)[row as usize] & (1 << (GLYPH_W - 1 - col)) != 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_printable_glyph_but_space_has_ink_and_glyphs_are_distinct() {
        for code in FIRST + 1..=LAST {
            let rows = glyph_rows(char::from(code));
            assert!(
                rows.iter().any(|r| *r != 0),
                "glyph {:?} is blank",
                char::from(code)
            );
        }
        for a in FIRST..=LAST {
            for b in a + 1..=LAST {
                assert_ne!(
                    glyph_rows(char::from(a)),
                    glyph_rows(char::from(b)),
                    "glyphs {:?} and {:?} are the same",
                    char::from(a),
                    char::from(b)
                );
            }
        }
        assert_eq!(glyph_rows(' '), [0; 7]);
    }

    #[test]
    fn characters_outside_the_table_draw_as_question_mark() {
        assert_eq!(glyph_rows('é'), glyph_rows('?'));
        assert_eq!(glyph_rows('\n'), glyph_rows('?'));
        // The letter H: both side columns set on every row, the bar on the middle row.
        for row in 0..GLYPH_H {
            assert!(glyph_pixel('H', 0, row) && glyph_pixel('H', 4, row));
            assert_eq!(glyph_pixel('H', 2, row), row == 3);
        }
        assert!(!glyph_pixel('H', 5, 0) && !glyph_pixel('H', 0, 7));
    }
}
