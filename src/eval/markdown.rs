//! GitHub-flavoured markdown tables, so report writers say what a table holds instead of
//! spelling out its pipes and separator row.

/// How a column's cells sit; numbers are right-aligned so their digits line up when rendered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Align {
    Left,
    Right,
}

impl Align {
    fn separator(self) -> &'static str {
        match self {
            Align::Left => "---",
            Align::Right => "---:",
        }
    }
}

/// A table: a header row, one alignment per column and the body rows, rendered by
/// [`Table::render`] as one line per row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Table {
    headers: Vec<String>,
    align: Vec<Align>,
    rows: Vec<Vec<String>>,
}

impl Table {
    /// A table with these column headers, every column left-aligned.
    pub fn new<I, S>(headers: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        let headers: Vec<String> = headers.into_iter().map(Into::into).collect();
        let align = vec![Align::Left; headers.len()];
        Table {
            headers,
            align,
            rows: Vec::new(),
        }
    }

    /// Columns `first..` right-aligned: the usual shape, a name column and then figures.
    pub fn right_from(mut self, first: usize) -> Self {
        for a in self.align.iter_mut().skip(first) {
            *a = Align::Right;
        }
        self
    }

    /// Appends a body row. A row shorter than the header is padded with empty cells and a
    /// longer one keeps its extra cells, so a mistake shows in the output instead of panicking.
    pub fn row<I, S>(&mut self, cells: I) -> &mut Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        let mut cells: Vec<String> = cells.into_iter().map(Into::into).collect();
        if cells.len() < self.headers.len() {
            cells.resize(self.headers.len(), String::new());
        }
        self.rows.push(cells);
        self
    }

    /// Header, separator and body rows, each line ending in a newline.
    pub fn render(&self) -> String {
        let mut out = line(&self.headers);
        out.push('|');
        for a in &self.align {
            out.push_str(a.separator());
            out.push('|');
        }
        out.push('\n');
        for row in &self.rows {
            out.push_str(&line(row));
        }
        out
    }
}

fn line(cells: &[String]) -> String {
    format!("| {} |\n", cells.join(" | "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_headers_alignment_and_rows() {
        let mut t = Table::new(["Class", "frames", "of"]).right_from(1);
        t.row(["Car", "5", "7"])
            .row(vec!["Van".to_string(), "1".into(), "2".into()]);
        assert_eq!(
            t.render(),
            "| Class | frames | of |\n|---|---:|---:|\n| Car | 5 | 7 |\n| Van | 1 | 2 |\n"
        );
    }

    #[test]
    fn an_empty_table_is_its_header_and_a_short_row_is_padded() {
        let mut t = Table::new(["A", "B"]);
        assert_eq!(t.render(), "| A | B |\n|---|---|\n");
        t.row(["x"]);
        assert_eq!(t.render(), "| A | B |\n|---|---|\n| x |  |\n");
    }
}
