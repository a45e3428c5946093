// The band and the stiffness ellipsoid drawn at runtime: a LineRenderer from the hand to the
// anchor, and a sphere mesh scaled and rotated into the energy ellipsoid of the plan the command
// follows, a child of the robot base. Gizmos (the sample's OnDrawGizmos) show in the Editor only;
// these show in a build and in a headset. The numbers come from PlanDrawing (plain C#).
#if UNITY_5_3_OR_NEWER
using System;
using UnityEngine;

namespace Exoserve
{
    /// <summary>Made by a component in Start (from the main thread); Update once per frame after
    /// reading the command; Dispose in OnDestroy. Materials: give your own (a transparent one suits
    /// the ellipsoid); otherwise one is made from the first of "Universal Render Pipeline/Unlit",
    /// "Unlit/Color", "Sprites/Default", "Standard" that the build contains (add it to Always
    /// Included Shaders, or give a material, when none is).</summary>
    public sealed class PlanVisuals : IDisposable
    {
        static readonly string[] Shaders = { "Universal Render Pipeline/Unlit", "Unlit/Color", "Sprites/Default", "Standard" };

        readonly GameObject bandObject;
        readonly GameObject ellipsoidObject;
        readonly LineRenderer band;
        readonly Renderer ellipsoidRenderer;
        readonly PlanDrawing drawing = new PlanDrawing();
        readonly Material bandMaterial, ellipsoidMaterial;
        readonly bool ownBand, ownEllipsoid;
        Transform parent;

        /// <summary>The band's colour while the command follows a fresh plan.</summary>
        public Color FreshColor = Color.yellow;
        /// <summary>The band's colour otherwise (ramping, holding, safe).</summary>
        public Color WarningColor = Color.red;
        /// <summary>The ellipsoid's colour (alpha is honoured by a transparent material only).</summary>
        public Color EllipsoidColor = new Color(0f, 1f, 1f, 0.35f);
        /// <summary>The band's width [m].</summary>
        public float BandWidth = 0.01f;

        /// <param name="robotBase">the exoskeleton's base: the ellipsoid is its child, so the
        /// plan's "unity" frame is its local frame</param>
        /// <param name="bandMaterial">the band's material, or null</param>
        /// <param name="ellipsoidMaterial">the ellipsoid's material, or null</param>
        public PlanVisuals(Transform robotBase, Material bandMaterial = null, Material ellipsoidMaterial = null)
        {
            bandObject = new GameObject("exoserve band");
            band = bandObject.AddComponent<LineRenderer>();
            band.positionCount = 2;
            band.useWorldSpace = true;
            ownBand = bandMaterial == null;
            this.bandMaterial = bandMaterial ?? MakeMaterial();
            if (this.bandMaterial != null) band.sharedMaterial = this.bandMaterial;

            ellipsoidObject = GameObject.CreatePrimitive(PrimitiveType.Sphere);
            ellipsoidObject.name = "exoserve stiffness ellipsoid";
            var collider = ellipsoidObject.GetComponent<Collider>();
            if (collider != null) UnityEngine.Object.Destroy(collider);  // drawn, not touched
            ellipsoidRenderer = ellipsoidObject.GetComponent<Renderer>();
            ownEllipsoid = ellipsoidMaterial == null;
            this.ellipsoidMaterial = ellipsoidMaterial ?? MakeMaterial();
            if (this.ellipsoidMaterial != null && ellipsoidRenderer != null) ellipsoidRenderer.sharedMaterial = this.ellipsoidMaterial;
            Reparent(robotBase);
            bandObject.SetActive(false);
            ellipsoidObject.SetActive(false);
        }

        /// <summary>What is drawn (the numbers), for a HUD or a test.</summary>
        public PlanDrawing Drawing { get { return drawing; } }

        /// <summary>The band's LineRenderer.</summary>
        public LineRenderer Band { get { return band; } }

        /// <summary>The ellipsoid's GameObject (a child of the robot base).</summary>
        public GameObject EllipsoidObject { get { return ellipsoidObject; } }

        static Material MakeMaterial()
        {
            foreach (var name in Shaders)
            {
                var shader = Shader.Find(name);
                if (shader != null) return new Material(shader);
            }
            return null;
        }

        static void Paint(Material material, Color colour)
        {
            if (material == null) return;
            material.color = colour;  // _Color (built-in shaders)
            if (material.HasProperty("_BaseColor")) material.SetColor("_BaseColor", colour);  // URP
        }

        void Reparent(Transform robotBase)
        {
            if (robotBase == parent) return;
            parent = robotBase;
            ellipsoidObject.transform.SetParent(robotBase, false);
        }

        /// <summary>Draw the band from <paramref name="handWorld"/> to
        /// <paramref name="anchorWorld"/> (world space) and the ellipsoid of
        /// <paramref name="plan"/> (PlanSession.CommandPlan) at <paramref name="handLocal"/>
        /// (the robot base's frame), its softest semi-axis <paramref name="size"/> [m]; hidden when
        /// the command is Safe. The band shows the warning colour unless the command is Plan.</summary>
        public void Update(Transform robotBase, CommandKind command, PlanResponse plan, Vector3 handWorld,
                           Vector3 anchorWorld, Vector3 handLocal, float size)
        {
            Reparent(robotBase);
            drawing.Update(command, plan, size);
            bandObject.SetActive(true);
            band.startWidth = band.endWidth = BandWidth;
            var colour = drawing.BandFresh ? FreshColor : WarningColor;
            band.startColor = band.endColor = colour;
            if (ownBand) Paint(bandMaterial, colour);
            band.SetPosition(0, handWorld);
            band.SetPosition(1, anchorWorld);
            ellipsoidObject.SetActive(drawing.EllipsoidVisible);
            if (!drawing.EllipsoidVisible) return;
            if (ownEllipsoid) Paint(ellipsoidMaterial, EllipsoidColor);
            var t = ellipsoidObject.transform;
            var r = drawing.Rotation;
            var s = drawing.Scale;
            t.localPosition = handLocal;
            t.localRotation = new Quaternion((float)r[0], (float)r[1], (float)r[2], (float)r[3]);
            t.localScale = new Vector3((float)s[0], (float)s[1], (float)s[2]);
        }

        /// <summary>Hide both (a component that is disabled, or has no base to draw on).</summary>
        public void Hide()
        {
            bandObject.SetActive(false);
            ellipsoidObject.SetActive(false);
        }

        /// <summary>Destroys the two GameObjects and the materials made here.</summary>
        public void Dispose()
        {
            UnityEngine.Object.Destroy(bandObject);
            UnityEngine.Object.Destroy(ellipsoidObject);
            if (ownBand && bandMaterial != null) UnityEngine.Object.Destroy(bandMaterial);
            if (ownEllipsoid && ellipsoidMaterial != null) UnityEngine.Object.Destroy(ellipsoidMaterial);
        }
    }
}
#endif
