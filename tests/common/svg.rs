//! SVG checks shared by the figure tests: well-formedness, and the texts of a group.

/// Checks that every tag is closed in order, that entities are escaped, and returns the
/// number of elements.
pub fn well_formed(svg: &str) -> usize {
    assert_eq!(svg.matches("<svg").count(), 1, "one <svg>");
    assert_eq!(svg.matches("</svg>").count(), 1, "one </svg>");
    assert!(svg.trim_start().starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    let mut stack: Vec<&str> = Vec::new();
    let mut elements = 0;
    let mut rest = svg;
    while let Some(open) = rest.find('<') {
        let text = &rest[..open];
        assert!(!text.contains('>'), "stray '>' in text {text:?}");
        check_entities(text);
        let close = rest[open..].find('>').expect("unterminated tag") + open;
        let tag = &rest[open + 1..close];
        assert!(!tag.contains('<'), "'<' inside tag {tag:?}");
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(stack.pop(), Some(name.trim()), "mismatched </{name}>");
        } else {
            elements += 1;
            let name = tag
                .split_whitespace()
                .next()
                .unwrap_or("")
                .trim_end_matches('/');
            assert!(
                !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric()),
                "{tag:?}"
            );
            // Attribute values are quoted: an even number of quotes.
            assert_eq!(
                tag.matches('"').count() % 2,
                0,
                "unbalanced quotes in {tag:?}"
            );
            check_entities(tag);
            if !tag.ends_with('/') {
                stack.push(name);
            }
        }
        rest = &rest[close + 1..];
    }
    assert!(stack.is_empty(), "unclosed tags {stack:?}");
    elements
}

fn check_entities(s: &str) {
    for (k, _) in s.match_indices('&') {
        let tail = &s[k..];
        assert!(
            ["&amp;", "&lt;", "&gt;", "&quot;", "&apos;"]
                .iter()
                .any(|e| tail.starts_with(e)),
            "unescaped & in {s:?}"
        );
    }
}

/// The texts (`<text ...>TEXT</text>`) inside the first `<g class="CLASS"` group of `svg`, in
/// order; empty if there is no such group.
pub fn texts_in(svg: &str, class: &str) -> Vec<String> {
    let Some(start) = svg.find(&format!("<g class=\"{class}\"")) else {
        return Vec::new();
    };
    // The group ends at the `</g>` that closes it (groups nest).
    let body = &svg[start..];
    let mut depth = 0;
    let mut end = body.len();
    for (k, _) in body.match_indices('<') {
        if body[k..].starts_with("<g ") || body[k..].starts_with("<g>") {
            depth += 1;
        } else if body[k..].starts_with("</g>") {
            depth -= 1;
            if depth == 0 {
                end = k;
                break;
            }
        }
    }
    texts(&body[..end])
}

/// Every `<text ...>TEXT</text>` of `svg`, in order.
pub fn texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| Some(t[t.find('>')? + 1..t.find("</text>")?].to_string()))
        .collect()
}

/// The opening tags (`<elem class="CLASS" ...>`, without the angle brackets) of `svg`'s
/// elements of that class.
pub fn tags<'a>(svg: &'a str, elem: &str, class: &str) -> Vec<&'a str> {
    let open = format!("<{elem} class=\"{class}\"");
    svg.match_indices(&open)
        .filter_map(|(k, _)| svg[k + 1..].split('>').next())
        .collect()
}

/// The numeric attribute `name` of an opening tag.
pub fn attr(tag: &str, name: &str) -> f64 {
    let key = format!(" {name}=\"");
    let start = tag
        .find(&key)
        .unwrap_or_else(|| panic!("no {name} in {tag}"))
        + key.len();
    let value = &tag[start..start + tag[start..].find('"').unwrap()];
    value
        .parse()
        .unwrap_or_else(|_| panic!("{name}={value:?} in {tag}"))
}

/// The text of the first `<text class="CLASS" ...>` of `svg`.
pub fn text_of(svg: &str, class: &str) -> Option<String> {
    let start = svg.find(&format!("<text class=\"{class}\""))?;
    texts(&svg[start..]).into_iter().next()
}
