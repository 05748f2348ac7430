//! HTML pieces of the report: escaping, how a JSON value is shown, nested tables of any JSON value,
//! and the page's inline style sheet and self-check script.

use std::fmt::{self, Write as _};

use serde_json::Value;

use crate::plot::fmt_num;

/// HTML-escape text.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            _ => o.push(c),
        }
    }
    o
}

/// A JSON number as `f64`.
pub(super) fn jf(v: Option<&Value>) -> Option<f64> {
    v.and_then(|v| v.as_f64())
}

/// A JSON value as the report shows it: numbers short, `–` for none.
pub(super) fn show(v: Option<&Value>) -> String {
    match v {
        None | Some(Value::Null) => "–".into(),
        Some(Value::Number(n)) => n.as_f64().map_or_else(|| n.to_string(), fmt_num),
        Some(Value::String(s)) => s.clone(),
        Some(Value::Bool(b)) => b.to_string(),
        Some(v) => v.to_string(),
    }
}

/// The deadline misses of summary.json's `deadline_misses`, per task.
pub(super) fn misses(d: &Value) -> String {
    format!(
        "detect {}, avoid {}",
        show(d.get("detect")),
        show(d.get("avoid"))
    )
}

/// Render any JSON value as nested tables.
pub(super) fn json_table(h: &mut String, v: &Value) -> fmt::Result {
    match v {
        Value::Object(m) if !m.is_empty() => {
            writeln!(h, "<table>")?;
            for (k, x) in m {
                write!(h, "<tr><th>{}</th><td>", esc(k))?;
                json_table(h, x)?;
                writeln!(h, "</td></tr>")?;
            }
            writeln!(h, "</table>")
        }
        Value::Array(a) if !a.is_empty() && a.iter().any(|x| x.is_object() || x.is_array()) => {
            if a.iter().all(|x| x.is_array() || !x.is_object()) && a.len() <= 200 {
                let items: Vec<String> = a.iter().map(|x| esc(&x.to_string())).collect();
                write!(h, "{}", items.join("<br>"))
            } else {
                writeln!(h, "<table>")?;
                for (i, x) in a.iter().enumerate() {
                    write!(h, "<tr><th>{i}</th><td>")?;
                    json_table(h, x)?;
                    writeln!(h, "</td></tr>")?;
                }
                writeln!(h, "</table>")
            }
        }
        other => write!(h, "{}", esc(&show(Some(other)))),
    }
}

pub(super) const STYLE: &str = "
body{font-family:'DejaVu Sans',Verdana,Arial,sans-serif;margin:24px auto;max-width:1560px;padding:0 16px;color:#111;background:#fff}
h1{font-size:26px;margin:0 0 12px} h2{font-size:20px;margin:28px 0 8px;border-bottom:1px solid #ccc;padding-bottom:4px}
table{border-collapse:collapse;margin:6px 0 12px;font-size:14px}
th,td{border:1px solid #bbb;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#eef0f5} td.num{text-align:right;font-variant-numeric:tabular-nums}
.verdict{padding:12px 16px;border-radius:6px;font-size:20px;font-weight:bold;margin:8px 0}
.ok{background:#dff3e0;border:2px solid #2e8b3a;color:#14501c}
.bad{background:#fbe0e0;border:2px solid #c62828;color:#7a0f0f}
td.okc{color:#14501c;font-weight:bold} td.badc{color:#b71c1c;font-weight:bold}
figure{margin:12px 0 24px} figure img{max-width:100%;height:auto;border:1px solid #ddd}
figcaption{font-size:14px;color:#333;margin-top:4px}
tr.WARNING_HI td,tr.FATAL td{background:#fdecea} tr.WARNING_LO td{background:#fff8e1}
.small{font-size:13px;color:#444} nav a{margin-right:14px}
";

pub(super) const SCRIPT: &str = r#"
(function(){
  var errors=[];
  window.addEventListener('error',function(e){
    var t=e.target;
    errors.push(t&&t.tagName?('failed to load '+t.tagName.toLowerCase()):String(e.message||'error'));
  },true);
  function check(){
    var imgs=Array.prototype.slice.call(document.images);
    var good=imgs.filter(function(i){return i.complete&&i.naturalWidth>0;});
    var el=document.getElementById('selfcheck');
    var ok=good.length===imgs.length&&errors.length===0;
    el.textContent='images decoded: '+good.length+'/'+imgs.length+(errors.length?('; errors: '+errors.join(', ')):'');
    el.setAttribute('data-status',ok?'ok':'fail');
    document.body.setAttribute('data-selfcheck',ok?'ok':'fail');
  }
  if(document.readyState==='complete'){check();}else{window.addEventListener('load',check);}
})();
"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_html() {
        assert_eq!(
            esc("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
    }
}
