//! Keeping the record: journal appends and evidence files. Every write is
//! checked; a failure stops the robot at once and ends the run.

use super::*;

impl Mission<'_> {
    /// Appends a record; when that fails, the robot is stopped at once (the
    /// hand held still, a held container kept) before the error is returned.
    pub(super) fn record(
        &mut self,
        event: Event,
        evidence: Vec<EvidenceRef>,
    ) -> Result<(), StorageError> {
        let (order, line) = (self.order_id.clone(), self.line);
        let (now, base_odom) = (self.robot.now(), self.odom());
        if let Some(j) = self.journal.as_deref_mut() {
            let (kind, mut payload) = event.to_kind_and_payload();
            payload["robot_time_s"] = json!(now);
            payload["base_odom"] = json!(base_odom);
            let r = j.append(NewRecord {
                order_id: Some(order),
                line,
                kind,
                payload,
                evidence,
            });
            match r {
                Ok(rec) => {
                    if let Some(o) = self.observer.as_deref_mut() {
                        o.record(now, &rec);
                    }
                }
                Err(e) => {
                    self.robot.stop();
                    return Err(e.into());
                }
            }
        }
        Ok(())
    }

    /// Whether evidence is being kept (callers skip encoding otherwise).
    pub(super) fn keeps_evidence(&self) -> bool {
        self.cfg.evidence && self.journal.is_some()
    }

    /// Stores evidence bytes, remembering the file for the line's report.
    /// Like [`Mission::record`], a failure stops the robot at once.
    pub(super) fn evidence(
        &mut self,
        bytes: &[u8],
        ext: &str,
        role: &str,
    ) -> Result<Vec<EvidenceRef>, StorageError> {
        let keep = self.cfg.evidence;
        let Some(j) = self.journal.as_deref_mut().filter(|_| keep) else {
            return Ok(vec![]);
        };
        match j.store_evidence(bytes, ext, role) {
            Ok(e) => {
                self.line_evidence.push(e.file.clone());
                Ok(vec![e])
            }
            Err(e) => {
                self.robot.stop();
                Err(e.into())
            }
        }
    }

    /// An image (greyscale or colour) as PNG evidence.
    pub(super) fn evidence_png<P, C>(
        &mut self,
        img: &image::ImageBuffer<P, C>,
        role: &str,
    ) -> Result<Vec<EvidenceRef>, StorageError>
    where
        P: image::PixelWithColorType,
        [P::Subpixel]: image::EncodableLayout,
        C: std::ops::Deref<Target = [P::Subpixel]>,
    {
        if !self.keeps_evidence() {
            return Ok(vec![]);
        }
        let mut buf = std::io::Cursor::new(Vec::new());
        if let Err(source) = img.write_to(&mut buf, image::ImageFormat::Png) {
            self.robot.stop();
            return Err(StorageError::Encode {
                role: role.to_string(),
                source,
            });
        }
        self.evidence(buf.get_ref(), "png", role)
    }

    /// A depth frame as PCD evidence.
    pub(super) fn evidence_pcd(
        &mut self,
        cloud: &kitpick_cloud::PointCloud,
        role: &str,
    ) -> Result<Vec<EvidenceRef>, StorageError> {
        if !self.keeps_evidence() {
            return Ok(vec![]);
        }
        let pcd = kitpick_cloud::write_pcd(cloud, kitpick_cloud::PcdEncoding::BinaryCompressed);
        self.evidence(&pcd, "pcd", role)
    }
}
