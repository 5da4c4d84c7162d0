//! JSON objects whose key order is kept, both ways: serde_json's `Map` (and so every `Value`
//! object, `json!` included) sorts its keys, but GR00T's modality groups and LeRobot's features
//! and statistics read best in the order they were given.

use std::fmt;

use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::Value;

/// A JSON object as its (key, value) pairs, in file order.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Ordered<V>(pub Vec<(String, V)>);

impl<V> Ordered<V> {
    pub fn get(&self, key: &str) -> Option<&V> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }
}

impl<V: Serialize> Serialize for Ordered<V> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

impl<'de, V: Deserialize<'de>> Deserialize<'de> for Ordered<V> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct OrderedVisitor<V>(std::marker::PhantomData<V>);
        impl<'de, V: Deserialize<'de>> Visitor<'de> for OrderedVisitor<V> {
            type Value = Ordered<V>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut access: A) -> Result<Self::Value, A::Error> {
                let mut pairs: Vec<(String, V)> = Vec::new();
                let mut seen = std::collections::HashSet::new();
                while let Some((k, v)) = access.next_entry::<String, V>()? {
                    if !seen.insert(k.clone()) {
                        return Err(serde::de::Error::custom(format!("key `{k}` appears twice")));
                    }
                    pairs.push((k, v));
                }
                Ok(Ordered(pairs))
            }
        }
        deserializer.deserialize_map(OrderedVisitor(std::marker::PhantomData))
    }
}

/// A JSON document whose objects serialize in the order they were built.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Node {
    /// An array, number, string, null (or an object of at most one key: `Value` would sort
    /// a larger one).
    Leaf(Value),
    Object(Vec<(String, Node)>),
}

impl Node {
    pub fn object<K: Into<String>>(pairs: impl IntoIterator<Item = (K, Node)>) -> Node {
        Node::Object(pairs.into_iter().map(|(k, v)| (k.into(), v)).collect())
    }
}

impl From<Value> for Node {
    fn from(value: Value) -> Node {
        Node::Leaf(value)
    }
}

impl Serialize for Node {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Node::Leaf(value) => value.serialize(serializer),
            Node::Object(pairs) => {
                let mut map = serializer.serialize_map(Some(pairs.len()))?;
                for (k, v) in pairs {
                    map.serialize_entry(k, v)?;
                }
                map.end()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_order_survives_a_round_trip_and_a_repeated_key_is_refused() {
        let text = r#"{"z":1,"a":2,"m":3}"#;
        let back: Ordered<u32> = serde_json::from_str(text).unwrap();
        assert_eq!(back.0[0], ("z".to_string(), 1));
        assert_eq!(back.get("m"), Some(&3));
        assert_eq!(serde_json::to_string(&back).unwrap(), text);
        let err = serde_json::from_str::<Ordered<u32>>(r#"{"a":1,"a":2}"#).unwrap_err();
        assert!(err.to_string().contains("`a` appears twice"), "{err}");
        let node = Node::object([
            ("z", Node::from(serde_json::json!([1]))),
            (
                "a",
                Node::object([
                    ("y", Node::from(Value::Null)),
                    ("b", Node::from(serde_json::json!("s"))),
                ]),
            ),
        ]);
        assert_eq!(
            serde_json::to_string(&node).unwrap(),
            r#"{"z":[1],"a":{"y":null,"b":"s"}}"#
        );
    }
}
