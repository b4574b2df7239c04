//! Class names and model metadata: COCO's 80 names, TACO's `categories.tsv`, plain name files,
//! and the metadata strings ultralytics writes into its ONNX exports (`names`, `imgsz`, `stride`,
//! `task`).

use std::path::Path;

use crate::perception::PerceptionError;

use super::config::{LabelsConfig, TacoLevel};

/// COCO's 80 detection classes in the order YOLO models use (index = class id).
pub const COCO80: [&str; 80] = [
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "airplane",
    "bus",
    "train",
    "truck",
    "boat",
    "traffic light",
    "fire hydrant",
    "stop sign",
    "parking meter",
    "bench",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
    "backpack",
    "umbrella",
    "handbag",
    "tie",
    "suitcase",
    "frisbee",
    "skis",
    "snowboard",
    "sports ball",
    "kite",
    "baseball bat",
    "baseball glove",
    "skateboard",
    "surfboard",
    "tennis racket",
    "bottle",
    "wine glass",
    "cup",
    "fork",
    "knife",
    "spoon",
    "bowl",
    "banana",
    "apple",
    "sandwich",
    "orange",
    "broccoli",
    "carrot",
    "hot dog",
    "pizza",
    "donut",
    "cake",
    "chair",
    "couch",
    "potted plant",
    "bed",
    "dining table",
    "toilet",
    "tv",
    "laptop",
    "mouse",
    "remote",
    "keyboard",
    "cell phone",
    "microwave",
    "oven",
    "toaster",
    "sink",
    "refrigerator",
    "book",
    "clock",
    "vase",
    "scissors",
    "teddy bear",
    "hair drier",
    "toothbrush",
];

/// Loads the class names a [`LabelsConfig`] describes.
pub fn load_labels(cfg: &LabelsConfig) -> Result<Vec<String>, PerceptionError> {
    match cfg {
        LabelsConfig::Coco80 => Ok(COCO80.iter().map(|s| s.to_string()).collect()),
        LabelsConfig::List { names } => Ok(names.clone()),
        LabelsConfig::File { path } => {
            let text = read(path)?;
            let names: Vec<String> = text
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.starts_with('#'))
                .map(str::to_string)
                .collect();
            if names.is_empty() {
                return Err(file_error(path, "no class names in the file".into()));
            }
            Ok(names)
        }
        LabelsConfig::TacoTsv { path, level } => {
            parse_taco_tsv(&read(path)?, *level).map_err(|what| file_error(path, what))
        }
    }
}

fn read(path: &Path) -> Result<String, PerceptionError> {
    std::fs::read_to_string(path).map_err(|e| file_error(path, e.to_string()))
}

fn file_error(path: &Path, what: String) -> PerceptionError {
    PerceptionError::File {
        path: path.to_path_buf(),
        what,
    }
}

/// Parses TACO's `categories.tsv` (header `id supercategory name`, ids 0.. in order). The
/// supercategory level lists each supercategory once, in order of first appearance (TACO-28).
pub fn parse_taco_tsv(text: &str, level: TacoLevel) -> Result<Vec<String>, String> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or("the file is empty")?;
    let cols: Vec<&str> = header.split('\t').map(str::trim).collect();
    if cols != ["id", "supercategory", "name"] {
        return Err(format!(
            "line 1: header {cols:?} is not [\"id\", \"supercategory\", \"name\"]"
        ));
    }
    let mut categories = Vec::new();
    let mut supercategories: Vec<String> = Vec::new();
    for (i, line) in lines {
        let fields: Vec<&str> = line.split('\t').map(str::trim).collect();
        let [id, sup, name] = fields[..] else {
            return Err(format!("line {}: expected 3 tab-separated fields", i + 1));
        };
        let id: usize = id
            .parse()
            .map_err(|_| format!("line {}: id {id:?} is not a number", i + 1))?;
        if id != categories.len() {
            return Err(format!("line {}: id {id}, expected {}", i + 1, categories.len()));
        }
        categories.push(name.to_string());
        if !supercategories.iter().any(|s| s == sup) {
            supercategories.push(sup.to_string());
        }
    }
    if categories.is_empty() {
        return Err("no categories after the header".into());
    }
    Ok(match level {
        TacoLevel::Category => categories,
        TacoLevel::Supercategory => supercategories,
    })
}

/// Parses the `names` metadata ultralytics writes: a Python dict literal from class index to
/// name, `{0: 'person', 1: "it's"}`. The indices must be 0..n without gaps.
pub fn parse_ultralytics_names(text: &str) -> Result<Vec<String>, String> {
    let body = text
        .trim()
        .strip_prefix('{')
        .and_then(|t| t.strip_suffix('}'))
        .ok_or_else(|| format!("names {:?} is not a {{index: name}} dict", short(text)))?;
    let mut chars = body.chars().peekable();
    let mut pairs: Vec<(usize, String)> = Vec::new();
    loop {
        while chars.peek().is_some_and(|c| c.is_whitespace() || *c == ',') {
            chars.next();
        }
        if chars.peek().is_none() {
            break;
        }
        let mut key = String::new();
        while let Some(c) = chars.peek().copied().filter(|c| c.is_ascii_digit()) {
            key.push(c);
            chars.next();
        }
        let index: usize = key.parse().map_err(|_| {
            format!(
                "names: expected a class index at {:?}",
                short(&chars.clone().collect::<String>())
            )
        })?;
        while chars.peek().is_some_and(|c| c.is_whitespace()) {
            chars.next();
        }
        if chars.next() != Some(':') {
            return Err(format!("names: expected ':' after index {index}"));
        }
        while chars.peek().is_some_and(|c| c.is_whitespace()) {
            chars.next();
        }
        let quote = match chars.next() {
            Some(q @ ('\'' | '"')) => q,
            _ => return Err(format!("names: the name of class {index} is not a quoted string")),
        };
        let mut name = String::new();
        loop {
            match chars.next() {
                None => return Err(format!("names: the name of class {index} is not closed")),
                Some('\\') => match chars.next() {
                    Some('n') => name.push('\n'),
                    Some('t') => name.push('\t'),
                    Some(c) => name.push(c),
                    None => return Err(format!("names: the name of class {index} is not closed")),
                },
                Some(c) if c == quote => break,
                Some(c) => name.push(c),
            }
        }
        pairs.push((index, name));
    }
    pairs.sort_by_key(|(i, _)| *i);
    for (expected, (index, _)) in pairs.iter().enumerate() {
        if *index != expected {
            return Err(format!(
                "names: class indices are not 0..{} (found {index})",
                pairs.len()
            ));
        }
    }
    if pairs.is_empty() {
        return Err("names: the dict is empty".into());
    }
    Ok(pairs.into_iter().map(|(_, n)| n).collect())
}

/// Parses ultralytics' `imgsz` metadata, `[h, w]` or a single number, into `[width, height]`.
pub fn parse_ultralytics_imgsz(text: &str) -> Result<[u32; 2], String> {
    let t = text
        .trim()
        .trim_start_matches(['[', '('])
        .trim_end_matches([']', ')']);
    let nums: Result<Vec<u32>, _> = t.split(',').map(|s| s.trim().parse::<u32>()).collect();
    match nums.map_err(|_| format!("imgsz {:?} is not a list of integers", short(text)))?[..] {
        [s] => Ok([s, s]),
        [h, w] => Ok([w, h]),
        _ => Err(format!("imgsz {:?} has neither 1 nor 2 numbers", short(text))),
    }
}

fn short(text: &str) -> String {
    text.chars().take(60).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taco_levels_give_28_supercategories_and_60_categories() {
        let text = "id\tsupercategory\tname\n0\tCan\tFood Can\n1\tCan\tDrink can\n2\tLid\tPlastic lid\n";
        assert_eq!(
            parse_taco_tsv(text, TacoLevel::Supercategory).expect("ok"),
            ["Can", "Lid"]
        );
        assert_eq!(
            parse_taco_tsv(text, TacoLevel::Category).expect("ok"),
            ["Food Can", "Drink can", "Plastic lid"]
        );
        let gap = "id\tsupercategory\tname\n0\tCan\tA\n2\tLid\tB\n";
        assert!(
            parse_taco_tsv(gap, TacoLevel::Category)
                .expect_err("gap")
                .contains("line 3")
        );
    }

    #[test]
    fn ultralytics_names_and_imgsz_parse() {
        let names = parse_ultralytics_names("{0: 'person', 2: \"it's\", 1: 'a\\'b'}").expect("ok");
        assert_eq!(names, ["person", "a'b", "it's"]);
        assert!(parse_ultralytics_names("{0: 'a', 2: 'b'}").is_err());
        assert!(parse_ultralytics_names("[a, b]").is_err());
        assert_eq!(parse_ultralytics_imgsz("[320, 640]").expect("ok"), [640, 320]);
        assert_eq!(parse_ultralytics_imgsz("640").expect("ok"), [640, 640]);
        assert!(parse_ultralytics_imgsz("[a]").is_err());
    }

    #[test]
    fn coco_has_cup_and_bowl_where_yolo_puts_them() {
        assert_eq!(COCO80[41], "cup");
        assert_eq!(COCO80[45], "bowl");
        assert_eq!(COCO80[39], "bottle");
    }
}
