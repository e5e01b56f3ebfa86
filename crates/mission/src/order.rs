//! Kitting orders (TOML or JSON) and their validation against the site map,
//! before the robot moves.

use crate::site::SiteMap;
use serde::{Deserialize, Serialize};

/// A kitting order.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Order {
    /// Order ID (journal key).
    pub order_id: String,
    /// Batch the kit is for.
    #[serde(default)]
    pub batch: Option<String>,
    /// What to pick, in order.
    pub lines: Vec<OrderLine>,
}

/// One container to move.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OrderLine {
    /// Rack ID.
    pub rack: String,
    /// Shelf row, 1-based from the bottom.
    pub row: usize,
    /// Column, 1-based from the left.
    pub column: usize,
    /// Expected container label.
    pub container: String,
    /// Trolley slot as [row, column], 1-based.
    pub slot: [usize; 2],
}

/// An order file that is not an order.
#[derive(Debug, thiserror::Error)]
pub enum OrderError {
    /// Not valid JSON, or not an order's fields.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// Not valid TOML, or not an order's fields (with the line, when known).
    #[error("{}{message}", .line.map(|l| format!("line {l}: ")).unwrap_or_default())]
    Toml {
        /// Line of the error, 1-based.
        line: Option<usize>,
        /// What is wrong.
        message: String,
    },
}

impl Order {
    /// Parses TOML or JSON (by the first non-blank character).
    pub fn parse(text: &str) -> Result<Self, OrderError> {
        if text.trim_start().starts_with('{') {
            Ok(serde_json::from_str(text)?)
        } else {
            toml::from_str(text).map_err(|e| OrderError::Toml {
                line: e
                    .span()
                    .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1),
                message: e.message().trim().to_string(),
            })
        }
    }

    /// Checks the order against the site: every problem found, or nothing.
    pub fn validate(&self, site: &SiteMap) -> Result<(), Vec<String>> {
        let mut errs = Vec::new();
        if self.order_id.trim().is_empty() {
            errs.push("the order has an empty order_id".to_string());
        }
        if self.lines.is_empty() {
            errs.push("the order has no lines".to_string());
        }
        let mut slots = std::collections::HashMap::new();
        let mut locations = std::collections::HashMap::new();
        for (i, l) in self.lines.iter().enumerate() {
            let n = i + 1;
            match site.rack(&l.rack) {
                None => errs.push(format!(
                    "line {n}: unknown rack {:?} (the site has {})",
                    l.rack,
                    site.racks
                        .iter()
                        .map(|r| r.id.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )),
                Some(r) => {
                    if l.row == 0 || l.row > r.rows() || l.column == 0 || l.column > r.columns {
                        errs.push(format!("line {n}: rack {} has rows 1..{} and columns 1..{}, not row {} column {}", r.id, r.rows(), r.columns, l.row, l.column));
                    } else {
                        match site.container_at(&l.rack, l.row, l.column) {
                            None => errs.push(format!(
                                "line {n}: no container is registered at rack {} row {} column {}",
                                l.rack, l.row, l.column
                            )),
                            Some(c) if c.label != l.container => errs.push(format!(
                                "line {n}: rack {} row {} column {} holds {:?}, not {:?}",
                                l.rack, l.row, l.column, c.label, l.container
                            )),
                            Some(_) => {}
                        }
                    }
                }
            }
            let t = &site.trolley;
            if l.slot[0] == 0 || l.slot[0] > t.rows || l.slot[1] == 0 || l.slot[1] > t.columns {
                errs.push(format!(
                    "line {n}: trolley {} has slot rows 1..{} and columns 1..{}, not {:?}",
                    t.id, t.rows, t.columns, l.slot
                ));
            }
            if let Some(prev) = slots.insert(l.slot, n) {
                errs.push(format!(
                    "line {n}: slot {:?} is already used by line {prev}",
                    l.slot
                ));
            }
            if let Some(prev) = locations.insert((l.rack.clone(), l.row, l.column), n) {
                errs.push(format!(
                    "line {n}: rack {} row {} column {} is already picked by line {prev}",
                    l.rack, l.row, l.column
                ));
            }
        }
        if errs.is_empty() {
            Ok(())
        } else {
            Err(errs)
        }
    }

    /// The default kit: every registered container of the site, row by row,
    /// into the trolley slots from the back row (farthest from the robot)
    /// to the front, each row left to right.
    pub fn default_for(site: &SiteMap, order_id: &str) -> Self {
        let t = &site.trolley;
        let lines = site
            .containers
            .iter()
            .take(t.rows * t.columns)
            .enumerate()
            .map(|(i, c)| OrderLine {
                rack: c.rack.clone(),
                row: c.row,
                column: c.column,
                container: c.label.clone(),
                // Back row first: the hand then never carries a container
                // over one already standing in a nearer row.
                slot: [t.rows - i / t.columns, i % t.columns + 1],
            })
            .collect();
        Order {
            order_id: order_id.to_string(),
            batch: Some("demo".into()),
            lines,
        }
    }
}
