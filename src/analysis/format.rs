//! Plain-text rendering of Arrow tables (schema and first rows), for `mpcbo show`.
use arrow_array::{Array, RecordBatch};
use arrow_cast::display::{ArrayFormatter, FormatOptions};

/// Cell `row` of `col` as text (`null` for nulls).
pub fn cell(col: &dyn Array, row: usize) -> String {
    let opts = FormatOptions::default().with_null("null");
    match ArrayFormatter::try_new(col, &opts) {
        Ok(f) => f.value(row).to_string(),
        Err(_) => "?".into(),
    }
}

/// `name: type` per field, one a line, indented by `indent`.
pub fn schema_text(batch: &RecordBatch, indent: &str) -> String {
    batch
        .schema()
        .fields()
        .iter()
        .map(|f| {
            format!(
                "{indent}{}: {}{}\n",
                f.name(),
                f.data_type(),
                if f.is_nullable() { " (nullable)" } else { "" }
            )
        })
        .collect()
}

/// The first `n` rows as an aligned text table.
pub fn head_text(batch: &RecordBatch, n: usize, indent: &str) -> String {
    let n = n.min(batch.num_rows());
    let schema = batch.schema();
    let mut cols: Vec<Vec<String>> = Vec::new();
    for (i, f) in schema.fields().iter().enumerate() {
        let mut c = vec![f.name().to_string()];
        let opts = FormatOptions::default().with_null("null");
        let fmt = ArrayFormatter::try_new(batch.column(i).as_ref(), &opts).ok();
        for r in 0..n {
            c.push(fmt.as_ref().map_or("?".into(), |f| f.value(r).to_string()));
        }
        cols.push(c);
    }
    let widths: Vec<usize> = cols
        .iter()
        .map(|c| c.iter().map(|s| s.chars().count()).max().unwrap_or(0))
        .collect();
    let mut out = String::new();
    for r in 0..=n {
        out.push_str(indent);
        for (c, w) in cols.iter().zip(&widths) {
            out.push_str(&format!("{:>w$}  ", c[r], w = *w));
        }
        out.truncate(out.trim_end().len());
        out.push('\n');
    }
    if batch.num_rows() > n {
        out.push_str(&format!("{indent}... {} more rows\n", batch.num_rows() - n));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::TableBuilder;

    #[test]
    fn head_aligns_columns_and_counts_the_rest() {
        let b = TableBuilder::new()
            .column("id", vec![1u32, 22, 333])
            .column("x", vec![Some(0.5), None, Some(2.0)])
            .build()
            .unwrap();
        let t = head_text(&b, 2, "");
        assert_eq!(t, "id     x\n 1   0.5\n22  null\n... 1 more rows\n");
        assert!(schema_text(&b, "  ").contains("  x: Float64 (nullable)"));
        assert_eq!(cell(b.column(1).as_ref(), 2), "2.0");
    }
}
