//! The IIIF identifier of a relit image: `{texture_id}` alone is the texture
//! under the default light [`DEFAULT_LIGHT`] (straight above, along the camera
//! axis, k = 1); `{texture_id};light=X,Y,Z` or `;light=AZ:EL` (degrees) and an
//! optional `;k=K` name any other, parsed exactly as `/relight`'s `light=` and
//! `k=` (`http::params`). The router has already percent-decoded the path
//! segment, so `%3B` is `;`. A `;` survives OpenSeadragon's URL building (it
//! appends `/region/size/0/default.jpg` to the `id`), where a query would not.

use uuid::Uuid;

use crate::http::params::{parse_id, parse_k, parse_light, RequestError};
use crate::model::LightDir;

use super::IiifError;

/// The light of a bare texture id: (0, 0, 1), straight above.
pub const DEFAULT_LIGHT: &str = "0,0,1";

/// A parsed identifier.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageId {
    pub texture: Uuid,
    pub light: LightDir,
    pub k: f32,
    /// The light and k as typed (spaces removed), for the canonical identifier.
    light_text: Option<String>,
    k_text: Option<String>,
}

/// Either kind of identifier error (request values or IIIF syntax).
#[derive(Debug, PartialEq)]
pub enum IdError {
    Request(RequestError),
    Iiif(IiifError),
}

impl From<RequestError> for IdError {
    fn from(e: RequestError) -> IdError {
        IdError::Request(e)
    }
}

impl From<IiifError> for IdError {
    fn from(e: IiifError) -> IdError {
        IdError::Iiif(e)
    }
}

impl ImageId {
    pub fn parse(text: &str) -> Result<ImageId, IdError> {
        let mut parts = text.split(';');
        let texture = parse_id("texture", parts.next().unwrap_or_default())?;
        let (mut light_text, mut k_text) = (None, None);
        for part in parts {
            let bad = || IiifError::BadIdentifier(part.chars().take(64).collect());
            let (name, value) = part.split_once('=').ok_or_else(bad)?;
            let value: String = value.chars().filter(|c| !c.is_whitespace()).collect();
            let slot = match name.trim() {
                "light" => &mut light_text,
                "k" => &mut k_text,
                _ => return Err(bad().into()),
            };
            if slot.replace(value).is_some() {
                return Err(bad().into());
            }
        }
        let light = parse_light(Some(light_text.as_deref().unwrap_or(DEFAULT_LIGHT)))?;
        let k = parse_k(k_text.as_deref())?;
        Ok(ImageId {
            texture,
            light,
            k,
            light_text,
            k_text,
        })
    }

    /// The identifier of the same texture under another light (same k).
    pub fn with_light(&self, light: &str) -> Result<ImageId, IdError> {
        let mut text = format!("{};light={light}", self.texture);
        if let Some(k) = &self.k_text {
            text.push_str(&format!(";k={k}"));
        }
        ImageId::parse(&text)
    }

    /// The identifier as the `id` of info.json carries it: texture id, then
    /// `;light=` and `;k=` as given (the characters of both are URI-safe, so
    /// no percent-encoding is needed).
    pub fn canonical(&self) -> String {
        let mut text = self.texture.to_string();
        if let Some(light) = &self.light_text {
            text.push_str(";light=");
            text.push_str(light);
        }
        if let Some(k) = &self.k_text {
            text.push_str(";k=");
            text.push_str(k);
        }
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelError;

    const ID: &str = "0191d2a0-0000-7000-8000-000000000000";

    #[test]
    fn bare_ids_take_the_default_light() {
        let id = ImageId::parse(ID).unwrap();
        assert_eq!(id.light, LightDir::new(0.0, 0.0, 1.0).unwrap());
        assert_eq!(id.k, 1.0);
        assert_eq!(id.canonical(), ID);
    }

    #[test]
    fn lights_and_k_parse_as_relight_does() {
        let id = ImageId::parse(&format!("{ID};light=0.3,-0.2,0.9;k=1.5")).unwrap();
        assert_eq!(id.light, parse_light(Some("0.3,-0.2,0.9")).unwrap());
        assert_eq!(id.k, 1.5);
        assert_eq!(id.canonical(), format!("{ID};light=0.3,-0.2,0.9;k=1.5"));
        let az = ImageId::parse(&format!("{ID};light=135:30")).unwrap();
        assert_eq!(az.light, parse_light(Some("135:30")).unwrap());
        // k first, spaces dropped; canonical order is light then k
        let k_first = ImageId::parse(&format!("{ID};k=2; light = -45 : 10")).unwrap();
        assert_eq!(k_first.light, parse_light(Some("-45:10")).unwrap());
        assert_eq!(k_first.canonical(), format!("{ID};light=-45:10;k=2"));
        let raking = az.with_light("0:20").unwrap();
        assert_eq!(raking.canonical(), format!("{ID};light=0:20"));
    }

    #[test]
    fn bad_identifiers() {
        assert!(matches!(
            ImageId::parse("nope;light=0,0,1"),
            Err(IdError::Request(RequestError::BadId { .. }))
        ));
        assert!(matches!(
            ImageId::parse(&format!("{ID};light=0,0,0")),
            Err(IdError::Request(RequestError::Light(ModelError::BadLight(_))))
        ));
        assert!(matches!(
            ImageId::parse(&format!("{ID};k=-1")),
            Err(IdError::Request(RequestError::BadK(_)))
        ));
        for bad in [";", ";light", ";mode=x", ";light=0,0,1;light=1,0,1", ";k=1;k=2"] {
            assert!(
                matches!(
                    ImageId::parse(&format!("{ID}{bad}")),
                    Err(IdError::Iiif(IiifError::BadIdentifier(_)))
                ),
                "{bad}"
            );
        }
    }
}
