//! ASCII map files for `env.map = "file"`: `#` blocked, `.` free, the first
//! line of a map its top row (y = H - 1), maps separated by blank lines. Each
//! env draws one of them at every episode start. Bad files are one line
//! naming the file, the line and the fix. A file's map cannot be redrawn into
//! another shape, so `env.min_reachable` is checked here, at load, instead.

use crate::bail;
use crate::config::{Config, MapKind};
use crate::error::{Classify, Result};
use std::path::Path;

/// The maps of `cfg.env.map_file` as free-cell bitmasks, `MAP_WORDS` words
/// each (rows of `row_words` words, bit x & 31), back to back; empty unless
/// `env.map = "file"`.
pub fn load(cfg: &Config) -> Result<Vec<u32>> {
    if cfg.env.map != MapKind::File {
        return Ok(Vec::new());
    }
    let path = Path::new(&cfg.env.map_file);
    if cfg.env.map_file.is_empty() {
        bail!(
            Input,
            "env.map = \"file\" needs env.map_file = \"PATH\" naming an ASCII map file"
        );
    }
    let text = std::fs::read_to_string(path)
        .or_input(format_args!("cannot read env.map_file {}", path.display()))?;
    parse(&text, cfg.env.width, cfg.env.height, cfg.env.min_reachable).or_input(path.display())
}

/// Parses maps of `w` x `h` cells whose start region holds at least
/// `min_reachable` of their free cells; errors start with "line N".
pub fn parse(text: &str, w: u32, h: u32, min_reachable: f32) -> Result<Vec<u32>> {
    let row_words = w.div_ceil(32) as usize;
    let mut bank = Vec::new();
    let mut maps = 0;
    let mut rows: Vec<(usize, &str)> = Vec::new();
    let lines: Vec<&str> = text.lines().collect();
    for (i, line) in lines.iter().enumerate().chain([(lines.len(), &"")]) {
        let line = line.trim_end();
        if !line.is_empty() {
            rows.push((i + 1, line));
            continue;
        }
        if rows.is_empty() {
            continue;
        }
        maps += 1;
        let first = rows[0].0;
        if let Some((number, c)) = rows
            .iter()
            .find_map(|(n, row)| row.chars().find(|c| *c != '.' && *c != '#').map(|c| (n, c)))
        {
            bail!(
                Input,
                "line {number}: '{c}' in map {maps}: use '#' for blocked and '.' for free cells"
            );
        }
        if rows.len() != h as usize {
            bail!(
                Input,
                "line {first}: map {maps} has {} rows but env.height is {h} (or set env.height to match)",
                rows.len()
            );
        }
        if let Some((number, row)) = rows.iter().find(|r| r.1.chars().count() != w as usize) {
            bail!(
                Input,
                "line {number}: a row of {} cells in map {maps} but env.width is {w} (or set env.width to match)",
                row.chars().count()
            );
        }
        let mut words = vec![0u32; row_words * h as usize];
        for (r, (_, row)) in rows.iter().enumerate() {
            let y = h as usize - 1 - r;
            for (x, c) in row.chars().enumerate() {
                if c == '.' {
                    words[y * row_words + x / 32] |= 1 << (x % 32);
                }
            }
        }
        if words[0] & 1 == 0 {
            bail!(Input, "line {}: map {maps} blocks the start cell (0,0), the first character of its last row", rows[rows.len() - 1].0);
        }
        let reach = reachable(&words, w, h, row_words);
        if reach < 2 {
            bail!(
                Input,
                "line {first}: in map {maps} no free cell is reachable from the start (0,0)"
            );
        }
        let free: u32 = words.iter().map(|w| w.count_ones()).sum();
        let units = crate::config::min_reach_units(min_reachable);
        if !crate::cpu::env::map_accepted((reach as u32, free), units) {
            bail!(
                Input,
                "line {first}: in map {maps} the start (0,0) reaches {reach} of its {free} free cells, under env.min_reachable = {min_reachable}: open the walls around it, block the cells it cannot reach, or lower env.min_reachable"
            );
        }
        bank.extend(words);
        rows.clear();
    }
    if maps == 0 {
        bail!(
            Input,
            "no maps: write rows of '#' and '.', maps separated by blank lines"
        );
    }
    Ok(bank)
}

/// Cells reachable from (0,0), by breadth-first search.
fn reachable(words: &[u32], w: u32, h: u32, row_words: usize) -> usize {
    let free = |x: i32, y: i32| {
        x >= 0
            && y >= 0
            && x < w as i32
            && y < h as i32
            && words[y as usize * row_words + x as usize / 32] >> (x % 32) & 1 == 1
    };
    let mut seen = vec![false; (w * h) as usize];
    let mut queue = std::collections::VecDeque::from([(0i32, 0i32)]);
    seen[0] = true;
    let mut count = 0;
    while let Some((x, y)) = queue.pop_front() {
        count += 1;
        for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (nx, ny) = (x + dx, y + dy);
            if free(nx, ny) && !seen[(ny as u32 * w + nx as u32) as usize] {
                seen[(ny as u32 * w + nx as u32) as usize] = true;
                queue.push_back((nx, ny));
            }
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_parse_bottom_row_first_with_errors_naming_lines() {
        let text = "....\n.#..\n..#.\n....\n\n\n#...\n#...\n....\n....\n";
        let bank = parse(text, 4, 4, 0.5).unwrap();
        assert_eq!(bank.len(), 8);
        // Map 1, y = 2 (third line from the bottom is ".#.."): x = 1 blocked.
        assert_eq!(bank[2], 0b1101);
        assert_eq!(bank[1], 0b1011);
        // Map 2: the top two rows block x = 0.
        assert_eq!(&bank[4..8], &[0b1111, 0b1111, 0b1110, 0b1110]);
        let err = |t: &str| parse(t, 4, 4, 0.5).unwrap_err().to_string();
        assert!(err("....\n....\n....\n....\n\n....\n...\n....\n....\n")
            .starts_with("line 7: a row of 3 cells in map 2 but env.width is 4"));
        assert!(err("....\n..x.\n....\n....\n").starts_with("line 2: 'x' in map 1"));
        assert!(err("....\n....\n....\n#...\n").starts_with("line 4: map 1 blocks the start"));
        assert!(err("....\n....\n##..\n.#..\n")
            .starts_with("line 1: in map 1 no free cell is reachable"));
        assert!(err("\n\n").starts_with("no maps"));
        // Map 2 (from line 6): the start reaches 3 of its 11 free cells.
        let pocket = "....\n....\n....\n....\n\n....\n....\n####\n...#\n";
        assert_eq!(
            err(pocket),
            "line 6: in map 2 the start (0,0) reaches 3 of its 11 free cells, under env.min_reachable = 0.5: open the walls around it, block the cells it cannot reach, or lower env.min_reachable"
        );
        assert_eq!(parse(pocket, 4, 4, 0.27).unwrap().len(), 8);
        assert!(parse(pocket, 4, 4, 0.28).is_err());
        assert!(
            err("....\n....\n....\n").starts_with("line 1: map 1 has 3 rows but env.height is 4")
        );
    }
}
